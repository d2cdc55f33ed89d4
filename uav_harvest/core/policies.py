"""One interface for every policy that can fly a mission: learned Q-networks and the baselines.

A :class:`Policy` maps a :class:`~uav_harvest.core.state.MissionBatch` to requested actions int8
[N, I] (HOVER for UAVs that are not flying), ready for ``World.step``. :func:`load_policy_spec`
turns what a user types into one:

* ``greedy``: :class:`~uav_harvest.core.baselines.GreedyBaseline`, the battery-aware greedy
  planner (shortest paths, no channel knowledge);
* ``greedy-los``: :class:`~uav_harvest.core.baselines.LosGreedyBaseline`, "oracle greedy (knows
  LoS map)": the same planner reading the hidden LoS table;
* ``greedy-rollout``: :class:`~uav_harvest.core.rollout.GreedyRollout`, greedy improved by one step
  of rollout (simulates every action; an oracle reference of the room greedy leaves, slow);
* ``random``: uniformly random actions;
* a path: a safetensors policy file (``save_policy``), a training checkpoint (``save_checkpoint``,
  its online network), or a training output folder (its ``policy_best.safetensors``, else its last
  checkpoint); map-based and scalar-input (``observation.kind``) networks alike.

Learned policies act greedily on their Q-values (paper eq:greedy); :meth:`DqnPolicy.act_with_q_values`
also returns the Q-values of every flying UAV. A learned policy trained with the low-battery return
(``return_reserve`` in its file or checkpoint) leaves the way home to the safety controller, so it
should fly with that return on: :func:`flown_return_reserve` decides which return a mission uses.
"""
from __future__ import annotations

from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

from uav_harvest.core.maps import GridMap
from uav_harvest.core.state import MissionBatch
from uav_harvest.core.types import NUM_ACTIONS, Action, action_bits
from uav_harvest.errors import UserInputError

#: Names :func:`load_policy_spec` accepts besides paths, with what they are.
BASELINE_POLICIES = {
    "greedy": "greedy planner (shortest paths, no channel knowledge)",
    "greedy-los": "oracle greedy (knows LoS map)",
    "greedy-rollout": "rollout over greedy (simulates every action with the LoS map: an oracle reference)",
    "random": "uniformly random actions",
}
#: Files a training run writes into its output folder (``uav_harvest.core.training``), in the order
#: a folder given as a policy is searched.
RUN_FOLDER_POLICIES = ("policy_best.safetensors", "checkpoint_best.pt", "policy_last.safetensors",
                       "checkpoint_last.pt")
#: Agents per forward pass when acting for many missions at once (bounds the memory).
MAX_AGENTS_PER_FORWARD = 1024
#: Up to this many agents, a DqnPolicy with a ``precision`` decides through its CpuPolicy (ONNX Runtime).
SMALL_BATCH_AGENTS = 16
#: The probe a reduced precision is checked on (:func:`probe_inputs`): the observations of every flying
#: UAV at each of the first ``PROBE_STEPS`` steps of ``PROBE_MISSIONS`` scenarios of the map (seeds from
#: ``PROBE_SEED``) flown by the float32 network's greedy actions. Some 650-700 agents on manhattan32, so
#: that 99.5 % leaves room for 3 flipped near ties; flown in some 0.3 s, checked in 0.2 s more (one agent
#: per ONNX Runtime call, as in a node), twice that on a loaded 2-core machine.
PROBE_MISSIONS = 8
PROBE_STEPS = 40
PROBE_SEED = 19_000


@runtime_checkable
class Policy(Protocol):
    name: str  # short name: greedy, greedy-los, random, dqn
    description: str  # one line for humans (what it is, where it came from)

    def act(self, state: MissionBatch) -> np.ndarray:
        """Requested actions int8 [N, I] for every mission of ``state``; HOVER where a UAV is not flying."""
        ...


class BaselinePolicy:
    """A non-learned baseline (greedy, oracle greedy, random) behind the :class:`Policy` interface."""

    def __init__(self, name: str, description: str, baseline) -> None:
        self.name, self.description, self.baseline = name, description, baseline

    def act(self, state: MissionBatch) -> np.ndarray:
        return self.baseline.act(state)

    def act_with_equals(self, state: MissionBatch) -> tuple[np.ndarray, np.ndarray]:
        """(actions, bit mask uint8 of the actions as good as each one): the planner's own ties
        where it reports them (greedy), else only the action taken."""
        if hasattr(self.baseline, "act_with_equals"):
            return self.baseline.act_with_equals(state)
        actions = self.baseline.act(state)
        return actions, action_bits(actions)


class DqnPolicy:
    """Greedy actions of a Q-network on the observations of ``builder`` (one network for all UAVs):
    an :class:`~uav_harvest.core.observation.ObservationBuilder` (maps) or a
    :class:`~uav_harvest.core.observation.ScalarObservationBuilder` with its network.

    With a ``precision`` (one of ``uav_harvest.core.model.PRECISIONS``, CPU only) batches of up to
    ``SMALL_BATCH_AGENTS`` agents (a policy node's one UAV) go through a
    :class:`~uav_harvest.core.model.CpuPolicy` (the network exported to ONNX Runtime), a copy of the
    weights made here: give one only for weights that no longer change (new weights, new DqnPolicy).
    Larger batches, and every batch without a precision, call the network as is (e.g. the learner's
    live online network). A reduced precision (int8, int8_first) is checked on :func:`probe_inputs` of
    ``grid_map`` and falls back to fp32 where it takes the float32 network's greedy action too rarely
    on this CPU: ``precision_in_use`` and ``agreement`` say what came of it.
    """

    name = "dqn"

    def __init__(self, network, builder, description: str = "DDQN policy", device: str = "cpu",
                 precision: str | None = None, return_reserve: int | None = None, info=None,
                 grid_map: GridMap | None = None) -> None:
        self.network = network
        self.builder = builder
        self.return_reserve = return_reserve  # the low-battery return it was trained with (None: none)
        # What its policy file says (checkpoint.PolicyInfo: map, inputs, return, averaged_from); None for
        # a network that did not come from a policy file (a checkpoint, the learner's live network).
        self.info = info
        self.description = description + ("" if return_reserve is None else
                                          f", trained with the low-battery return (reserve {return_reserve})")
        self.device = device
        self.precision = precision
        self.small_batch = None
        if precision is not None and str(device) == "cpu":
            from uav_harvest.core.model import CpuPolicy

            probe = None
            if precision != "fp32":
                if grid_map is None:
                    raise ValueError(f"precision {precision} is checked on decisions on its map: give grid_map")
                probe = probe_inputs(network, builder, grid_map)
            self.small_batch = CpuPolicy(network, precision=precision, probe=probe)

    @property
    def precision_in_use(self) -> str | None:
        """The precision small batches are decided in (fp32 where a reduced one failed its check), or None."""
        return None if self.small_batch is None else self.small_batch.precision

    @property
    def agreement(self) -> float | None:
        """Share of probe decisions in which the reduced precision took the float32 network's greedy action
        (None: no reduced precision)."""
        return None if self.small_batch is None else self.small_batch.agreement

    def q_values_of(self, state: MissionBatch, agents: np.ndarray) -> np.ndarray:
        """Q-values float32 [A, 6] of ``agents`` (int [A, 2] of (mission, uav)), in chunks."""
        import torch

        if self.small_batch is not None and 0 < len(agents) <= SMALL_BATCH_AGENTS:
            observation = self.builder.build(state, agents)
            return self.small_batch.q_values(*observation.to_numpy())
        parts = []
        with torch.inference_mode():
            for start in range(0, len(agents), MAX_AGENTS_PER_FORWARD):
                observation = self.builder.build(state, agents[start:start + MAX_AGENTS_PER_FORWARD])
                parts.append(self.network(*observation.to_torch(self.device)).float().cpu().numpy())
        return np.concatenate(parts) if parts else np.zeros((0, NUM_ACTIONS), dtype=np.float32)

    def act_with_q_values(self, state: MissionBatch) -> tuple[np.ndarray, np.ndarray]:
        """(actions int8 [N, I], Q-values float32 [N, I, 6] with NaN where a UAV is not flying)."""
        agents = np.argwhere(state.uav_active)
        actions = np.full(state.uav_mask.shape, Action.HOVER, dtype=np.int8)
        q_values = np.full((*state.uav_mask.shape, NUM_ACTIONS), np.nan, dtype=np.float32)
        if len(agents):
            q = self.q_values_of(state, agents)
            q_values[agents[:, 0], agents[:, 1]] = q
            actions[agents[:, 0], agents[:, 1]] = q.argmax(axis=1)
        return actions, q_values

    def act(self, state: MissionBatch) -> np.ndarray:
        return self.act_with_q_values(state)[0]


def probe_inputs(network, builder, grid_map: GridMap, missions: int = PROBE_MISSIONS,
                 steps: int = PROBE_STEPS) -> tuple[np.ndarray, ...]:
    """The network's inputs (float32 arrays [P, ...]) of every flying UAV at each of the first ``steps``
    steps of ``missions`` seeded scenarios of ``grid_map`` flown by ``network``'s greedy actions (on the
    CPU, as built by ``builder``): the same arrays for the same weights."""
    import torch

    from uav_harvest.core.scenario import ScenarioSpec, sample_scenario
    from uav_harvest.core.world import World

    world = World(grid_map)
    state = world.reset([sample_scenario(grid_map, ScenarioSpec(), PROBE_SEED + k) for k in range(missions)])
    parts: list[tuple[np.ndarray, ...]] = []
    for _ in range(steps):
        agents = np.argwhere(state.uav_active)
        if not len(agents):
            break
        observation = builder.build(state, agents)
        with torch.inference_mode():
            q = network(*observation.to_torch("cpu")).float().numpy()
        parts.append(tuple(observation.to_numpy()))
        actions = np.full(state.uav_mask.shape, Action.HOVER, dtype=np.int8)
        actions[agents[:, 0], agents[:, 1]] = q.argmax(axis=1)
        state = world.step(actions).state
    return tuple(np.concatenate(arrays).astype(np.float32, copy=False) for arrays in zip(*parts, strict=True))


#: ``--return-reserve`` / ``return_reserve`` value that switches the low-battery return off.
RETURN_OFF = -1


def check_return_reserve(requested: int | None) -> None:
    """``--return-reserve`` is spare steps >= 0, or -1 for off (None: not given)."""
    if requested is not None and requested < RETURN_OFF:
        raise UserInputError(f"--return-reserve must be >= 0 steps (or {RETURN_OFF}: off), got {requested}")


def flown_return_reserve(policy, requested: int | None) -> int | None:
    """The low-battery return reserve a mission flies ``policy`` with (None: no return): ``requested``
    (-1: off) when given, else the one the policy was trained with (baselines, or no policy: none)."""
    check_return_reserve(requested)
    if requested is not None:
        return None if requested == RETURN_OFF else int(requested)
    return getattr(policy, "return_reserve", None)


def baseline_policy(name: str, grid_map: GridMap, los_table: np.ndarray | None = None, seed: int = 0) -> BaselinePolicy:
    """``greedy``, ``greedy-los``, ``greedy-rollout`` or ``random`` (seeded) as a :class:`Policy`."""
    from uav_harvest.core.baselines import GreedyBaseline, LosGreedyBaseline, RandomBaseline

    if name == "greedy":
        baseline = GreedyBaseline(grid_map)
    elif name == "greedy-los":
        baseline = LosGreedyBaseline(grid_map, los_table)
    elif name == "greedy-rollout":
        from uav_harvest.core.rollout import GreedyRollout

        baseline = GreedyRollout(grid_map, los_table)
    elif name == "random":
        baseline = RandomBaseline(seed)
    else:
        raise UserInputError(f"unknown baseline policy '{name}' (known: {', '.join(BASELINE_POLICIES)})")
    return BaselinePolicy(name, BASELINE_POLICIES[name], baseline)


def dqn_policy_from_network(network, grid_map: GridMap, observation_config, description: str = "DDQN policy",
                            device: str = "cpu") -> DqnPolicy:
    """Wrap a Q-network (e.g. the learner's online network, shared, not copied) as a policy; its
    observations are of ``observation_config.kind`` (maps or scalar)."""
    from uav_harvest.core.observation import observation_encoder

    return DqnPolicy(network, observation_encoder(grid_map, observation_config), description, device)


def load_policy_file(path: str | Path, grid_map: GridMap, device: str = "cpu", precision: str | None = None,
                     kind: str | None = None) -> DqnPolicy:
    """A safetensors policy file or a training checkpoint as a :class:`DqnPolicy` (map checked);
    ``precision`` as in :class:`DqnPolicy`; ``kind`` (maps / scalar) refuses a policy of the other
    observation kind."""
    from uav_harvest.core.checkpoint import check_kind
    from uav_harvest.core.observation import observation_encoder

    path = Path(path)
    if path.suffix == ".safetensors":
        from uav_harvest.core.checkpoint import load_policy

        network, info = load_policy(path, grid_map, kind=kind)
        builder = observation_encoder(grid_map, info.observation, info.max_uavs, info.max_devices)
        if info.kind == "maps" and (tuple(builder.global_shape) != tuple(info.global_shape)
                                    or builder.local_size != info.local_size):
            raise UserInputError(f"{path}: the network's inputs {info.global_shape}/{info.local_size} do not fit "
                                 f"map '{grid_map.name}' ({builder.global_shape}/{builder.local_size})")
        from uav_harvest.core.policy_averaging import averaged_description

        what = "DDQN policy file" if info.kind == "maps" else "scalar-input DDQN policy file"
        averaged = averaged_description(info.averaged_from)
        description = f"{what} {path}" + (f", {averaged}" if averaged else "")
        return DqnPolicy(network.to(device), builder, description, device, precision, info.return_reserve, info,
                         grid_map=grid_map)

    from uav_harvest.core.checkpoint import load_checkpoint

    checkpoint = load_checkpoint(path, grid_map)
    observation = checkpoint.config.observation
    check_kind(path, observation.kind, kind)
    builder = observation_encoder(grid_map, observation)
    network = builder.network()
    try:
        network.load_state_dict(checkpoint.agent["online"])
    except (KeyError, TypeError, RuntimeError) as error:
        raise UserInputError(f"{path}: checkpoint's network does not fit map '{grid_map.name}' ({error})") from None
    network.eval()
    what = "DDQN checkpoint" if observation.kind == "maps" else "scalar-input DDQN checkpoint"
    return DqnPolicy(network.to(device), builder, f"{what} {path} (step {checkpoint.step})", device, precision,
                     checkpoint.config.return_reserve, grid_map=grid_map)


#: Largest policy file the package ships (issue bar).
MAX_SHIPPED_BYTES = 10 * 1024 * 1024


def shipped_policies_folder() -> Path:
    return Path(__file__).resolve().parent.parent / "policies"


def shipped_policy_path(grid_map: GridMap) -> Path | None:
    """The policy shipped for a bundled map (``uav_harvest/policies/<map>.safetensors``), if there is one."""
    path = shipped_policies_folder() / f"{grid_map.name}.safetensors"
    return path if path.is_file() else None


def shipped_policy_metadata(grid_map: GridMap) -> dict | None:
    """The ``<map>.json`` written beside a shipped policy by :func:`ship_policy`, if there is one."""
    import json

    path = shipped_policies_folder() / f"{grid_map.name}.json"
    return json.loads(path.read_text()) if path.is_file() else None


def ship_policy(source: str | Path, map_name: str, *, episodes: int = 1000, seed: int = 0, dest: Path | None = None,
                progress: bool = False, command: str = "", recipe: dict | None = None) -> dict:
    """Copy a trained policy to ``<dest>/<map>.safetensors`` with a ``<map>.json`` of what it is and how it
    flies (its and greedy's Monte Carlo results on the same seeded scenarios); returns the metadata.

    A policy trained with the low-battery return (its file, else its run's checkpoint, says so) is shipped
    with that reserve recorded and evaluated flying with it; greedy flies as in the paper's Table 3."""
    import datetime
    import json

    import uav_harvest
    from uav_harvest.core.checkpoint import _atomic_write, load_checkpoint, save_policy
    from uav_harvest.core.evaluation import evaluate_policy
    from uav_harvest.core.maps import load_map
    from uav_harvest.core.world import WorldConfig

    grid_map = load_map(map_name)
    source = Path(source)
    policy = load_policy_spec(str(source), grid_map)
    if not isinstance(policy, DqnPolicy):
        raise UserInputError(f"{source}: a baseline cannot be shipped, only a trained policy")
    training: dict = {}
    averaged_from = policy.info.averaged_from if policy.info is not None else ()
    run = source if source.is_dir() else source.parent
    # The checkpoint saved with the shipped weights: the source itself, or its best / last sibling. Mean
    # weights (model average) have none: they record the files they are the mean of instead.
    names = (() if averaged_from else (source.name,) if source.suffix == ".pt" else
             ("checkpoint_last.pt", "checkpoint_best.pt") if "last" in source.name else
             ("checkpoint_best.pt", "checkpoint_last.pt"))
    if averaged_from:
        training = {"averaged_from": list(averaged_from)}
        # The run the snapshots came from, as it stood when the last of them was taken or later.
        last_run = Path(averaged_from[-1]).parent.parent
        if (last_run / "checkpoint_last.pt").is_file():
            checkpoint = load_checkpoint(last_run / "checkpoint_last.pt", grid_map)
            training |= {"run": str(last_run), "checkpoint": "checkpoint_last.pt", "steps": checkpoint.step,
                         "updates": int(checkpoint.agent["updates"]), "config": checkpoint.config.to_dict()}
    for name in names:
        if (run / name).is_file():
            checkpoint = load_checkpoint(run / name, grid_map)
            training = {"checkpoint": name, "steps": checkpoint.step, "updates": int(checkpoint.agent["updates"]),
                        "config": checkpoint.config.to_dict()}
            break
    # Policy files written before they recorded the return: the run's learning config says it.
    return_reserve = policy.return_reserve
    if return_reserve is None:
        return_reserve = (training.get("config") or {}).get("return_reserve")
    dest = Path(dest) if dest is not None else shipped_policies_folder()
    target = dest / f"{grid_map.name}.safetensors"
    dest.mkdir(parents=True, exist_ok=True)
    save_policy(target, policy.network, grid_map, policy.builder.config, return_reserve, averaged_from)
    size = target.stat().st_size
    if size > MAX_SHIPPED_BYTES:
        target.unlink()
        raise UserInputError(f"{source}: the policy file is {size / 1e6:.1f} MB, over the {MAX_SHIPPED_BYTES / 1e6:.0f} MB "
                             "a shipped policy may take")
    results = {}
    flown = ((load_policy_file(target, grid_map), return_reserve),
             (baseline_policy("greedy", grid_map), None))
    for label, (candidate, reserve) in zip(("evaluation", "greedy_evaluation"), flown):
        summary = evaluate_policy(grid_map, candidate, episodes, seed=seed, progress=progress,
                                  world_config=WorldConfig(return_reserve=reserve),
                                  description=f"{label.split('_')[0]} ({episodes} scenarios)").summary()
        results[label] = {key: summary[key] for key in ("episodes", "successful_landing", "collection_ratio", "cral",
                                                        "ci95")} | {"seed": seed, "return_reserve": reserve}
    metadata = {
        "map": grid_map.name, "map_hash": grid_map.content_hash, "file": str(target), "size_bytes": size,
        "source": str(source), "training": training, "return_reserve": return_reserve, **results,
        "package_version": uav_harvest.__version__,
        "shipped_at": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "command": command,
    }
    if recipe is not None:
        metadata["recipe"] = recipe
    text = json.dumps(metadata, indent=2, sort_keys=True) + "\n"
    _atomic_write(dest / f"{grid_map.name}.json", lambda temporary: Path(temporary).write_text(text))
    return metadata


def load_policy_spec(spec: str, grid_map: GridMap, *, los_table: np.ndarray | None = None, seed: int = 0,
                     device: str = "cpu", precision: str | None = None, kind: str | None = None) -> Policy:
    """``greedy`` | ``greedy-los`` | ``greedy-rollout`` | ``random`` | PATH (policy file, checkpoint, training
    folder) -> Policy.

    ``los_table`` only serves the oracles ``greedy-los`` and ``greedy-rollout`` (computed when omitted);
    ``seed`` seeds ``random``;
    ``precision`` gives a learned policy its ONNX Runtime small-batch path (:class:`DqnPolicy`); ``kind``
    (maps / scalar) refuses a learned policy of the other observation kind.
    """
    if spec in BASELINE_POLICIES:
        return baseline_policy(spec, grid_map, los_table, seed)
    path = Path(spec)
    if path.is_dir():
        for name in RUN_FOLDER_POLICIES:
            if (path / name).is_file():
                return load_policy_file(path / name, grid_map, device, precision, kind)
        raise UserInputError(f"{path}: folder holds no policy ({', '.join(RUN_FOLDER_POLICIES)})")
    if path.is_file():
        return load_policy_file(path, grid_map, device, precision, kind)
    raise UserInputError(f"policy '{spec}': not one of {', '.join(BASELINE_POLICIES)} and no such file or folder")
