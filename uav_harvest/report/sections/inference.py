"""Inference cost (paper §VI-A, Table 2) and decision latency: MFLOPs of the paper's variants and of the policy,
and single-decision latency measured as ``uav-harvest bench policy`` does
(:func:`uav_harvest.policy.latency.time_decisions`)."""
from __future__ import annotations

import os
from pathlib import Path

from uav_harvest.learning.facts import FLOP_NOTE, VARIANT_LABELS, model_info
from uav_harvest.learning.observation import ObservationBuilder, active_agents, observation_encoder
from uav_harvest.policy.latency import percentiles, time_decisions
from uav_harvest.report.context import LATENCY_PRECISION, ReportInputs
from uav_harvest.report.markdown import table
from uav_harvest.report.run_readers import run_facts
from uav_harvest.sim.scenario import ScenarioSpec, batch_from_scenarios, sample_scenario


def section(report: ReportInputs) -> list[str]:
    import torch  # deferred: torch

    from uav_harvest.learning.model import inference_flops  # deferred: torch

    contexts, settings, bar = report.contexts, report.settings, report.bar
    scalar_run: Path | None = settings.fig4.get("scalar")  # the Fig. 4 run of the scalar-input agent
    threads = torch.get_num_threads()
    lines = ["## Inference cost (paper Table 2) and decision latency", "", FLOP_NOTE, ""]
    rows, unfit = [], []
    for context in contexts:
        try:
            info = model_info(context.entry)
        except ValueError as error:  # a map too small for the uncentred variant's two valid convolutions
            unfit.append(f"map `{context.grid_map.name}`: {error}")
            continue
        finally:
            torch.set_num_threads(threads)  # model_info pins one thread
        paper = info["paper_mflops"] or {}
        for variant, label in VARIANT_LABELS.items():
            rows.append(
                [
                    context.grid_map.name,
                    label,
                    f"{info['parameters_by_variant'][variant]:,}",
                    f"{info['mflops'][variant]:.2f}",
                    f"{paper[variant]:g}" if variant in paper else "—",
                ]
            )
    if scalar_run is not None:
        facts = run_facts(scalar_run)
        maps = {context.grid_map.name: context.grid_map for context in contexts}
        if facts is not None and facts.config.observation.kind == "scalar" and facts.map_name in maps:
            from uav_harvest.learning.model import count_parameters  # deferred: torch

            network = observation_encoder(maps[facts.map_name], facts.config.observation).network()
            rows.append(
                [
                    facts.map_name,
                    "scalar input (Fig. 4 run)",
                    f"{count_parameters(network):,}",
                    f"{inference_flops(network, network.example_inputs()) / 1e6:.3f}",
                    "—",
                ]
            )
    lines += table(["map", "variant", "parameters", "MFLOPs (ours)", "MFLOPs (paper)"], rows)
    if unfit:
        lines += ["Table 2 variants not counted for " + "; ".join(unfit) + ".", ""]

    lines += [
        f"Latency of one decision (one agent: observation already built -> Q-values -> action) on this "
        f"machine's CPU with 1 torch thread, {settings.latency_iterations:,} timed decisions after "
        f"{settings.latency_warmup} warm-up ones, measured as `uav-harvest bench policy` does "
        "(the network exported to ONNX Runtime; int8_block, the policy node's default = int8 weights and "
        "activations of the first dense layer in blocks of 128 inputs; int8_first = int8 weights in the first "
        f"dense layer; int8 = in every dense layer; eager = the plain torch module). {os.cpu_count()} CPU "
        "cores; other work on the machine "
        "shows in the tails.",
        "",
    ]
    rows = []
    load_before = _load_average()
    torch.set_num_threads(1)
    try:
        for context in contexts:
            learned = context.learned
            if learned is not None:
                network, builder, weights = learned.network.eval(), learned.builder, "ours"
            else:
                with torch.random.fork_rng(devices=[]):
                    torch.manual_seed(settings.seed)
                    builder = ObservationBuilder(context.grid_map)
                    network, weights = builder.network().eval(), "random weights (no learned policy)"
            state = batch_from_scenarios([sample_scenario(context.grid_map, ScenarioSpec(num_uavs=1), settings.seed)])
            agent = active_agents(state)[:1]
            _, timings, observation_ns = time_decisions(
                network,
                builder,
                state,
                agent,
                iterations=settings.latency_iterations,
                warmup=settings.latency_warmup,
                headline=LATENCY_PRECISION,
                progress=settings.progress,
            )
            flops = inference_flops(network, network.example_inputs(1)) / 1e6
            for name, values in (*timings.items(), ("observation build", observation_ns)):
                stats = percentiles(values)
                rows.append(
                    [
                        context.grid_map.name,
                        weights,
                        name,
                        f"{flops:.2f}" if name != "observation build" else "—",
                        f"{stats['p50_ms']:.3f}",
                        f"{stats['p99_ms']:.3f}",
                    ]
                )
            bar.update(1)
    finally:
        torch.set_num_threads(threads)
    lines += table(["map", "weights", "decision", "MFLOPs", "p50 (ms)", "p99 (ms)"], rows)
    load_after = _load_average()
    if load_before is not None and load_after is not None:
        # The tails move with whatever else runs (a training, a test suite); say how busy the machine was.
        lines += [
            f"Machine load while timing (1-minute load average, {os.cpu_count()} cores): {load_before:.2f} "
            f"before, {load_after:.2f} after.",
            "",
        ]
    return lines


def _load_average() -> float | None:
    """The 1-minute load average, None where the OS has none (Windows)."""
    try:
        return os.getloadavg()[0]
    except (AttributeError, OSError):
        return None

