"""Shipped agents: trained policies that come with lkbench, each a weights file and a JSON card.

An agent is the final policy of one finished run (``lkbench agents export RUN_DIR --name NAME``): its
network's ``state_dict`` (``NAME.pt``, float32, no optimiser state, no buffers of training, no target
networks) and its card (``NAME.json``): the method and settings it was trained with, its observation,
the scenario it trained on (whose sensing, reward and termination its evaluations keep), budget, steps,
seed, the run's committed evaluations (metrics with their 95 % intervals, per scenario), the run folder it
came from, the machine it trained on, the weights' SHA-256 and size, and how to rebuild its network
(:mod:`baselines.policy_file`).

The catalogue is the folder :data:`AGENTS_DIR` inside the package (the wheel ships it). ``agent:NAME``
names a shipped agent wherever a policy is accepted (``lkbench eval --policy``), ``agent:PATH.json`` an
exported card elsewhere; :func:`load_agent` gives its policy, in eval mode, as the run evaluated it.
Reading and listing cards imports no torch.
"""

from __future__ import annotations

import difflib
import hashlib
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from baselines.precision import set_precision
from lkbench.atomic import write_json, write_with
from lkbench.errors import InputError
from lkbench.metrics import METRIC_KEYS
from lkbench.output_paths import PACKAGE_DIR, check_output_folder
from lkbench.run_folder import RunFolder, read_json_file
from lkbench.scenario import Scenario, scenario_from_dict

__all__ = [
    "AGENTS_DIR",
    "AGENT_PREFIX",
    "CARD_FORMAT",
    "AgentCard",
    "AgentError",
    "shipped_agents",
    "agents_in",
    "read_card",
    "agent_card",
    "load_agent",
    "export_agent",
    "is_agent_spec",
]

AGENTS_DIR = PACKAGE_DIR / "agents"
"""The shipped agents' folder: ``NAME.json`` and ``NAME.pt`` for each."""
AGENT_PREFIX = "agent:"
"""A policy SPEC that starts so names an agent: ``agent:NAME`` (shipped) or ``agent:PATH.json``."""
CARD_FORMAT = "lkbench-agent/1"
"""The ``format`` of the cards this lkbench writes and reads."""
_NAME = re.compile(r"^[a-z0-9][a-z0-9.+-]{0,63}$")
_CARD_KEYS = (
    "format",
    "name",
    "method",
    "observation",
    "method_settings",
    "precision",
    "seed",
    "budget",
    "steps",
    "trained_on",
    "scenario",
    "policy",
    "weights",
    "evaluations",
    "source",
)


class AgentError(InputError):
    """An unknown agent, a damaged agent file, or a run that cannot be exported: one line naming it (exit 2)."""


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@dataclass(frozen=True)
class AgentCard:
    """One agent's card (``NAME.json``), checked as read.

    :param path: the card file; the weights file lies beside it.
    :param data: the card's fields (see the module's docstring).
    """

    path: Path
    data: dict[str, Any]

    @property
    def name(self) -> str:
        return str(self.data["name"])

    @property
    def method(self) -> str:
        return str(self.data["method"])

    @property
    def observation(self) -> tuple[str, ...]:
        return tuple(self.data["observation"])

    @property
    def seed(self) -> int:
        return int(self.data["seed"])

    @property
    def budget(self) -> str:
        return str(self.data["budget"])

    @property
    def steps(self) -> int:
        return int(self.data["steps"])

    @property
    def trained_on(self) -> str:
        return str(self.data["trained_on"])

    @property
    def precision(self) -> str:
        return str(self.data["precision"])

    @property
    def scenario(self) -> dict[str, Any]:
        """The scenario it trained on, resolved (``config.yaml``'s ``scenario``)."""
        return dict(self.data["scenario"])

    @property
    def evaluations(self) -> dict[str, dict[str, Any]]:
        """The run's committed evaluations by the scenario driven on: trials, metrics, ci95, the log's file."""
        return dict(self.data["evaluations"])

    @property
    def source(self) -> dict[str, Any]:
        """The run folder it came from, that run model's SHA-256, the machine it trained on, versions."""
        return dict(self.data["source"])

    @property
    def machine(self) -> dict[str, Any]:
        """The machine it trained on (``config.yaml``'s ``machine``): CPU, kernels' instruction set, ..."""
        return dict(self.source.get("machine") or {})

    @property
    def weights_path(self) -> Path:
        return self.path.with_name(str(self.data["weights"]["file"]))

    @property
    def weights_sha256(self) -> str:
        return str(self.data["weights"]["sha256"])

    @property
    def size_bytes(self) -> int:
        """Bytes of the agent's two files, weights and card."""
        return int(self.data["weights"]["bytes"]) + self.path.stat().st_size

    def training_scenario(self) -> Scenario:
        """The scenario it trained on, as a :class:`~lkbench.scenario.Scenario`."""
        return scenario_from_dict(self.scenario, source=f"{AGENT_PREFIX}{self.name} (its training scenario)")

    def summary(self) -> dict[str, Any]:
        """What ``lkbench agents --json`` prints of it."""
        keys = ("name", "method", "observation", "seed", "budget", "steps", "trained_on", "precision")
        return {
            **{key: self.data[key] for key in keys},
            "size_bytes": self.size_bytes,
            "card": str(self.path),
            "evaluations": self.evaluations,
            "source": self.source,
        }


def read_card(path: Path) -> AgentCard:
    """The card at ``path``; :class:`AgentError` naming the file when it is unreadable or lacks a field."""
    try:
        data = read_json_file(path)
    except InputError as exc:
        raise AgentError(str(exc)) from None
    missing = [key for key in _CARD_KEYS if key not in data]
    if missing:
        raise AgentError(f"{path}: a damaged agent card, missing {', '.join(missing)} (allowed: the card as exported)")
    if data["format"] != CARD_FORMAT:
        raise AgentError(f"{path}: agent card format {data['format']!r} (allowed: {CARD_FORMAT})")
    return AgentCard(Path(path), data)


def agents_in(folder: Path) -> dict[str, AgentCard]:
    """The agents whose cards are in ``folder`` (``lkbench agents export --out`` wrote them), by name, in name
    order; :class:`AgentError` for a folder that is not there or a card that is damaged, naming it."""
    if not folder.is_dir():
        raise AgentError(f"{folder}: no such folder (allowed: a folder of agents lkbench agents export wrote)")
    cards = (read_card(path) for path in sorted(folder.glob("*.json")))
    return {card.name: card for card in cards}


def shipped_agents() -> dict[str, AgentCard]:
    """The shipped agents by name, in name order."""
    return agents_in(AGENTS_DIR)


def is_agent_spec(spec: str) -> bool:
    """Whether a policy SPEC names an agent (``agent:NAME`` or ``agent:PATH.json``)."""
    return spec.startswith(AGENT_PREFIX)


def agent_card(spec: str) -> AgentCard:
    """The card of ``spec``: a shipped agent's name, or the path of a card file (``.json``), with or without
    the ``agent:`` prefix; an unknown name is refused listing the shipped ones."""
    name = spec.removeprefix(AGENT_PREFIX)
    if name.endswith(".json") or "/" in name:
        if not Path(name).is_file():
            raise AgentError(f"{AGENT_PREFIX}{name}: no such agent card (allowed: a card lkbench agents export wrote)")
        return read_card(Path(name))
    known = sorted(path.stem for path in AGENTS_DIR.glob("*.json"))
    if name not in known:
        hint = difflib.get_close_matches(name, known, n=1)
        did_you_mean = f"; did you mean '{hint[0]}'?" if hint else ""
        raise AgentError(
            f"{AGENT_PREFIX}{name}: no such agent (allowed: {', '.join(known) or 'none shipped'}, or agent:PATH.json; "
            f"lkbench agents lists them){did_you_mean}"
        )
    return read_card(AGENTS_DIR / f"{name}.json")


def load_agent(spec: str | AgentCard) -> Any:
    """The agent's policy (a stable-baselines3 policy with ``predict(obs, deterministic=True)``), exactly the
    network its run evaluated: its weights checked against the card's SHA-256, in eval mode, in the precision
    it was trained and evaluated in.

    :param spec: a shipped agent's name, a card's path (``agent:`` in front or not), or its :class:`AgentCard`.
    :raises AgentError: an unknown name, or a card or weights file that is missing or damaged (naming it).
    """
    from baselines.policy_file import PolicyFileError, rebuild_policy

    card = spec if isinstance(spec, AgentCard) else agent_card(spec)
    weights = card.weights_path
    if not weights.is_file():
        raise AgentError(f"{weights}: missing (allowed: the weights file exported with {card.path.name})")
    found = _sha256(weights)
    if found != card.weights_sha256:
        raise AgentError(
            f"{weights}: a damaged agent weights file (SHA-256 {found[:12]}..., its card {card.path.name} says "
            f"{card.weights_sha256[:12]}...) (allowed: the file as exported)"
        )
    try:
        policy = rebuild_policy(card.data["policy"], weights)
    except PolicyFileError as exc:
        raise AgentError(f"{card.path}: its policy does not rebuild: {exc} (allowed: the card as exported)") from None
    set_precision(policy, card.precision, missing_ok=True)  # type: ignore[arg-type]
    return policy


def _evaluations(run: RunFolder) -> dict[str, dict[str, Any]]:
    """The run's finished evaluations (its own first) as a card holds them, by the scenario driven on."""
    kept: dict[str, dict[str, Any]] = {}
    for files in sorted(run.evaluations(), key=lambda files: files.suffix != ""):
        if not files.finished():
            continue
        result = read_json_file(files.json_path)
        kept[str(result["scenario"])] = {
            "trials": result["trials"],
            "eval_seed_base": result["eval_seed_base"],
            "eval_batch": result.get("eval_batch"),
            "precision": result.get("precision"),
            "metrics": {key: result[key] for key in METRIC_KEYS if key in result},
            "ci95": {key: result["ci95"][key] for key in METRIC_KEYS if key in result.get("ci95", {})},
            "steps_log": files.steps_path.name,
        }
    return kept


def _shown(path: Path) -> str:
    """``path`` relative to the working folder where it lies inside it (a checkout's ``results/...``)."""
    resolved = path.resolve()
    try:
        return resolved.relative_to(Path.cwd().resolve()).as_posix()
    except ValueError:
        return str(resolved)


def _destination(name: str, out: Path | None, replace: bool) -> Path:
    """The folder an export writes ``NAME.json`` and ``NAME.pt`` into, checked before any work."""
    written = (f"{name}.json", f"{name}.pt")
    if out is not None:
        return check_output_folder(out, "--out", written, replace)
    if not (PACKAGE_DIR.parent / "pyproject.toml").is_file():
        raise AgentError(
            f"the catalogue {AGENTS_DIR} is that of an installed lkbench, which a command never changes "
            "(allowed: --out DIR, a folder of your own; or export in a source checkout)"
        )
    present = [file for file in written if (AGENTS_DIR / file).exists()]
    if present and not replace:
        raise AgentError(f"--name: {name}: the catalogue already holds {', '.join(present)} (allowed: --replace)")
    return AGENTS_DIR


def export_agent(run_dir: Path, name: str, out: Path | None = None, replace: bool = False) -> AgentCard:
    """Make the agent ``name`` from the finished run in ``run_dir``: its final model's policy and its card.

    :param run_dir: a complete run folder of a method lkbench trains, with its ``model.zip``.
    :param name: the agent's name (lower case letters, digits, ``.``, ``+``, ``-``), e.g. ``ppo-seed4``.
    :param out: the folder to write into; None: the shipped catalogue (:data:`AGENTS_DIR`) of a source checkout.
    :param replace: replace an agent of that name already there.
    :raises AgentError: a bad name, a run that is not finished or has no model, an output that is taken.
    """
    if not _NAME.match(name):
        raise AgentError(f"--name: {name!r} (allowed: up to 64 lower-case letters, digits and . + -)")
    folder = _destination(name, None if out is None else Path(out), replace)
    run = RunFolder(run_dir)
    run.require_complete()
    config, method = run.read_config()
    if "policy" in config or not method.trains:
        raise AgentError(f"{run_dir}: a {method.name} folder, not a run lkbench trained (allowed: a learner's run)")
    if not run.model_path.is_file():
        raise AgentError(f"{run.model_path}: missing (allowed: a run folder with its final model)")
    evaluations = _evaluations(run)
    own = str(config["scenario"]["name"])
    if own not in evaluations:
        raise AgentError(f"{run_dir}: no evaluation on {own} (allowed: a run evaluated after training)")

    # Here, not at the top: the export loads the learners' code and torch, which listing agents does not need.
    from baselines.policy_file import PolicyFileError, describe_policy, policy_weights
    from lkbench.protocol import load_policy

    model = load_policy(method, run.model_path)
    try:
        record, weights = describe_policy(model.policy), policy_weights(model.policy)
    except PolicyFileError as exc:
        raise AgentError(f"{run.model_path}: its policy cannot be exported: {exc}") from None
    weights_path = folder / f"{name}.pt"
    write_with(weights_path, lambda tmp: tmp.write_bytes(weights))
    settings = config["method_settings"] or {}
    card = {
        "format": CARD_FORMAT,
        "name": name,
        "method": method.name,
        "observation": list(method.observation),
        "method_settings": settings,
        "precision": settings.get("precision", "fp32"),
        "seed": config["seed"],
        "budget": config["budget"],
        "steps": config["steps"],
        "trained_on": own,
        "captioner": config.get("captioner"),
        "scenario": config["scenario"],
        "policy": record,
        "weights": {
            "file": weights_path.name,
            "sha256": hashlib.sha256(weights).hexdigest(),
            "bytes": len(weights),
            "dtype": "float32",
        },
        "evaluations": evaluations,
        "source": {
            "run": _shown(run.path),
            "model_sha256": _sha256(run.model_path),
            "machine": config.get("machine"),
            "machines": run.machines(),
            "versions": config.get("versions"),
            "command": config.get("command"),
            "wall_s": run.wall_s(),
        },
    }
    card_path = write_json(folder / f"{name}.json", card)  # last: a card is there only with its weights
    return read_card(card_path)
