"""A training run folder: the files one run writes and reads, in one place.

What lives here, for every consumer (``uav-harvest train``, ``train --recipe``, the learner's pool,
``train --ros``, the report):

* the file names (defined in :mod:`~uav_harvest.learning.run_files`, below the Trainer that writes them,
  and re-exported here);
* :func:`open_run`: the one way to create a run or resume it, which refuses a bad resume with one message
  (:data:`RESUMABLE_KEYS` are the settings a resume may change);
* the readers: :func:`run_facts` (config and counters, from the checkpoint or exported logs),
  :func:`read_json_lines`, :func:`run_steps`, :func:`stored_return_reserve`, :func:`learner_progress`;
* the exported logs (``--logs-dest``): :func:`export_run_logs`, :func:`portable_run_log`.

A run folder holds (see learning/run_files.py for each): ``checkpoint_last.pt``, ``checkpoint_best.pt``,
``policy_best.safetensors``, ``policy_last.safetensors``, ``policies/``, ``evaluations.jsonl``,
``run_log.jsonl``, ``tensorboard/``; a learner's also ``learner.json`` and ``learner_journal.tsv``;
``train --ros`` adds ``logs/`` and ``bags/``; exported logs hold the two logs and ``run.json``.
"""
from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from uav_harvest.errors import UserInputError
from uav_harvest.files import atomic_write
from uav_harvest.learning.config import LearningConfig, learning_config_from_dict
from uav_harvest.learning.run_files import BAGS_DIR as BAGS_DIR
from uav_harvest.learning.run_files import CHECKPOINT_BEST as CHECKPOINT_BEST
from uav_harvest.learning.run_files import CHECKPOINT_LAST as CHECKPOINT_LAST
from uav_harvest.learning.run_files import EVALUATION_LOG as EVALUATION_LOG
from uav_harvest.learning.run_files import LEARNER_JOURNAL as LEARNER_JOURNAL
from uav_harvest.learning.run_files import LEARNER_STATS as LEARNER_STATS
from uav_harvest.learning.run_files import NODE_LOGS_DIR as NODE_LOGS_DIR
from uav_harvest.learning.run_files import POLICY_BEST as POLICY_BEST
from uav_harvest.learning.run_files import POLICY_HISTORY_DIR as POLICY_HISTORY_DIR
from uav_harvest.learning.run_files import POLICY_LAST as POLICY_LAST
from uav_harvest.learning.run_files import RESUMABLE_KEYS as RESUMABLE_KEYS
from uav_harvest.learning.run_files import RUN_FACTS as RUN_FACTS
from uav_harvest.learning.run_files import RUN_LOG as RUN_LOG
from uav_harvest.learning.run_files import RUN_LOGS as RUN_LOGS
from uav_harvest.learning.run_files import RUN_ONLY_KEYS as RUN_ONLY_KEYS
from uav_harvest.learning.run_files import TENSORBOARD_DIR as TENSORBOARD_DIR
from uav_harvest.learning.run_files import resume_refusal
from uav_harvest.sim.maps import GridMap
from uav_harvest.training.trainer import Trainer

# --- opening a run ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class RunWording:
    """How the opener of a run names things in its refusals (the CLI's options or a node's parameters)."""

    prefix: str = "resume"  # starts a refusal of a resume
    where: str = ""  # starts a refusal of a new run (before the folder)
    continue_hint: str = "resume it or choose another folder"
    out_label: str = "a run folder"  # what names the folder, in a refusal of a resume without one
    folder_label: str = ""  # starts a refusal of a folder that cannot be created (e.g. "--out ")
    #: setting (a LearningConfig key, dotted for nested ones, or ``seed``) -> how the user gives it
    labels: Mapping[str, str] = field(default_factory=dict)

    def label(self, key: str) -> str:
        return self.labels.get(key, key)

    def allowed(self) -> list[str]:
        return [self.label(key) for key in RESUMABLE_KEYS]


def holds_run(out: Path | None) -> bool:
    """Whether ``out`` holds a run to resume (its ``checkpoint_last.pt``)."""
    return out is not None and (Path(out) / CHECKPOINT_LAST).is_file()


def check_run_folder(out: Path, resume: bool, wording: RunWording = RunWording(), create: bool = False) -> None:
    """Refuse a folder that cannot take the run: a file, a run there already (new run), none there
    (resume); ``create`` makes the folder of a new run (before minutes of set-up)."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise UserInputError(f"{wording.where}{out}: exists and is not a folder")
    if resume:
        if not (out / CHECKPOINT_LAST).is_file():
            raise UserInputError(f"{wording.where}{out}: no {CHECKPOINT_LAST} to resume from")
        return
    if (out / CHECKPOINT_LAST).exists():
        raise UserInputError(
            f"{wording.where}{out}: already holds a training run ({CHECKPOINT_LAST}); {wording.continue_hint}"
        )
    if create:
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as error:
            raise UserInputError(
                f"{wording.where}{wording.folder_label}{out}: cannot create the folder ({error.strerror or error})"
            ) from None


def setting_of(config: LearningConfig, key: str) -> Any:
    """A setting of ``config`` by its (dotted) key, e.g. ``observation.kind``."""
    value: Any = config
    for part in key.split("."):
        value = getattr(value, part)
    return value


def with_settings(config: LearningConfig, settings: Mapping[str, Any]) -> LearningConfig:
    """``config`` with the (dotted) ``settings`` applied."""
    top: dict[str, Any] = {}
    nested: dict[str, dict[str, Any]] = {}
    for key, value in settings.items():
        head, _, tail = key.partition(".")
        if tail:
            nested.setdefault(head, {})[tail] = value
        else:
            top[key] = value
    for head, values in nested.items():
        top[head] = replace(top.get(head, getattr(config, head)), **values)
    return config.replace(**top) if top else config


def open_run(
    out: Path | None,
    grid_map: GridMap,
    config: LearningConfig,
    *,
    resume: bool,
    settings: Mapping[str, Any] | None = None,
    new_run: Mapping[str, Any] | None = None,
    config_file: str | Path | None = None,
    seed: int | None = None,
    init_from: str | Path | None = None,
    wording: RunWording = RunWording(),
    **trainer_options: Any,
) -> Trainer:
    """Create the run in ``out`` (None: in memory) or resume it; the Trainer.

    ``config`` is the learning config the caller read; ``settings`` (dotted keys, e.g.
    ``observation.kind``) are the ones the user set explicitly. A new run is ``config`` with the
    ``settings`` and ``new_run`` (e.g. a pre-fill the bags replace) applied, ``seed`` (default 0) and the
    weights of ``init_from``. A resumed run keeps its stored config and seed: of the ``settings`` it
    applies the :data:`RESUMABLE_KEYS` and refuses any other that differs from the stored value, as it
    refuses another ``seed``; with ``config_file`` (the file ``config`` came from, given on resume) the
    file's :data:`RUN_ONLY_KEYS` apply and it may differ from the stored config in nothing else.
    ``trainer_options`` go to the Trainer (device, progress, tensorboard).
    """
    settings = dict(settings or {})
    if not resume:
        if out is not None:
            check_run_folder(out, resume=False, wording=wording, create=True)
        run_config = with_settings(with_settings(config, settings), dict(new_run or {}))
        trainer = Trainer(grid_map, run_config, seed=seed or 0, out_dir=out, **trainer_options)
        if init_from is not None:
            trainer.initialize_from(init_from)
        return trainer
    if out is None:
        raise UserInputError(f"{wording.prefix} needs {wording.out_label}")
    overrides = {key: value for key, value in settings.items() if key in RESUMABLE_KEYS}
    if config_file is not None:
        overrides = {**{key: getattr(config, key) for key in RUN_ONLY_KEYS}, **overrides}
    trainer = Trainer.resume(out, grid_map, run_overrides=overrides, **trainer_options)
    if config_file is not None:
        stored, wanted = trainer.config.to_dict(), config.to_dict()
        differing = [key for key in stored if key not in overrides and stored[key] != wanted.get(key)]
        if differing:
            hint = (f" ({wording.labels['learning_rate']} LR changes its rate)"
                    if "learning_rate" in differing and "learning_rate" in wording.labels else "")
            raise UserInputError(
                f"{wording.prefix}: {config_file} differs from the run's stored config in {', '.join(differing)}; "
                "a resumed run keeps its config" + hint
            )
    if seed is not None and int(seed) != trainer.seed:
        raise resume_refusal(wording.prefix, wording.label("seed"), trainer.seed, wording.allowed())
    for key, value in settings.items():
        if key not in RESUMABLE_KEYS and setting_of(trainer.config, key) != value:
            raise resume_refusal(wording.prefix, wording.label(key), setting_of(trainer.config, key),
                                 wording.allowed())
    return trainer


# --- reading a run ---------------------------------------------------------------------------------


def read_json_lines(path: Path) -> list[dict]:
    """The JSON objects of a ``.jsonl`` log; a last line cut by a crash is skipped, any other bad line is
    bad input."""
    lines = []
    texts = Path(path).read_text().splitlines()
    for number, text in enumerate(texts, start=1):
        if not text.strip():
            continue
        try:
            line = json.loads(text)
        except ValueError:
            if number == len(texts):
                continue
            raise UserInputError(f"{path}:{number}: not a JSON line") from None
        if isinstance(line, dict):
            lines.append(line)
    return lines


@dataclass
class RunFacts:
    """What a training run folder says about itself (from its checkpoint, or exported logs' run.json)."""

    config: LearningConfig
    steps: int
    updates: int
    map_name: str


def run_facts(run: Path) -> RunFacts | None:
    """The stored config and counters of a run (checkpoint_last.pt, else checkpoint_best.pt, else the run.json of
    exported logs); None without any."""
    from uav_harvest.learning.checkpoint import load_checkpoint  # deferred: torch

    run = Path(run)
    for name in (CHECKPOINT_LAST, CHECKPOINT_BEST):
        if (run / name).is_file():
            checkpoint = load_checkpoint(run / name)
            return RunFacts(checkpoint.config, checkpoint.step, int(checkpoint.agent["updates"]), checkpoint.map_name)
    if (run / RUN_FACTS).is_file():  # a folder of exported logs (--logs-dest): no weights
        try:
            facts = json.loads((run / RUN_FACTS).read_text())
            config = learning_config_from_dict(facts["config"], source=str(run / RUN_FACTS))
            return RunFacts(config, int(facts["steps"]), int(facts["updates"]), str(facts["map"]))
        except (OSError, ValueError, KeyError, TypeError) as error:
            raise UserInputError(f"{run / RUN_FACTS}: not the facts of a training run ({error})") from None
    return None


def run_steps(run: Path) -> int:
    """Mission steps a run folder has reached, from the last line of its own run log (0: none)."""
    try:
        lines = (Path(run) / RUN_LOG).read_text().splitlines()
        return int(json.loads(lines[-1])["steps_end"]) if lines else 0
    except (OSError, ValueError, KeyError, TypeError):
        return 0


def stored_return_reserve(out: Path, grid_map: GridMap) -> int | None:
    """The low-battery return of the run in ``out``, as its last policy file records it."""
    from uav_harvest.learning.checkpoint import load_policy  # deferred: torch

    if not (Path(out) / POLICY_LAST).is_file():
        raise UserInputError(f"{out}: no {POLICY_LAST} (the learner writes it with every checkpoint)")
    return load_policy(Path(out) / POLICY_LAST, grid_map)[1].return_reserve


@dataclass(frozen=True)
class LearnerProgress:
    """What a learner process's ``learner.json`` says while it runs."""

    pid: int | None
    updates: int
    transitions: int
    finished: bool


def learner_progress(out: Path) -> LearnerProgress | None:
    """The learner's record in ``out`` (written atomically, so never half a file); None before the first."""
    try:
        stats = json.loads((Path(out) / LEARNER_STATS).read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(stats, dict):
        return None
    pid = stats.get("pid")
    return LearnerProgress(int(pid) if isinstance(pid, int) else None, int(stats.get("updates", 0)),
                           int(stats.get("transitions", 0)), bool(stats.get("finished", False)))


# --- the exported logs -----------------------------------------------------------------------------


def portable_run_log(data: bytes, root: Path | None = None) -> bytes:
    """A run_log.jsonl with every absolute path of its sessions' commands under ``root`` (default: the
    working directory) made relative to it: the exported log names no folder of the machine that trained."""
    root = (root or Path.cwd()).resolve()

    def portable(argument: str) -> str:
        path = Path(argument)
        return str(path.relative_to(root)) if path.is_absolute() and path.is_relative_to(root) else argument

    lines = []
    for line in data.decode().splitlines():
        session = json.loads(line) if line.strip() else None
        if isinstance(session, dict) and isinstance(session.get("command"), list):
            session["command"] = [portable(a) if isinstance(a, str) else a for a in session["command"]]
            line = json.dumps(session)
        lines.append(line)
    return ("\n".join(lines) + "\n").encode() if lines else b""


def export_run_logs(run: Path, dest: Path) -> list[Path]:
    """Copy a training run's small logs into ``dest``: its run_log.jsonl (machine paths made relative),
    evaluations.jsonl, and a run.json of its map, counters and learning config read from its checkpoint.
    Kilobytes and no weights, so they can be committed; the report reads such a folder like the run's
    (learning curves, training cost)."""
    from uav_harvest.learning.checkpoint import load_checkpoint  # deferred: torch

    run, dest = Path(run), Path(dest)
    written: list[Path] = []

    def put(path: Path, data: bytes) -> None:
        written.append(atomic_write(path, data, parents=True))

    for name in RUN_LOGS:
        if (run / name).is_file():
            data = (run / name).read_bytes()
            put(dest / name, portable_run_log(data) if name == RUN_LOG else data)
    if (run / CHECKPOINT_LAST).is_file():
        checkpoint = load_checkpoint(run / CHECKPOINT_LAST)
        facts = {"map": checkpoint.map_name, "steps": checkpoint.step,
                 "updates": int(checkpoint.agent["updates"]), "config": checkpoint.config.to_dict()}
        put(dest / RUN_FACTS, (json.dumps(facts, indent=1) + "\n").encode())
    return written
