"""A sweep file's schema and its validation: :class:`SweepSpec` (methods, outside policies, scenarios, seeds,
budget, workers, backend, ...) from a YAML file (:func:`load_sweep`) or a mapping (:func:`sweep_from_dict`),
its problems raised as one :class:`SweepError` with a ``SOURCE: field: problem (allowed)`` line each.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Annotated, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from baselines.registry import all_methods
from lkbench.plan import BUDGETS
from lkbench.policies import ALLOWED_SPECS, default_name, is_factory
from lkbench.protocol import EVAL_SEED_BASE
from lkbench.scenario import SCENARIO_DIR, InputProblems, format_errors

__all__ = ["SweepError", "SweepPolicy", "SweepSpec", "LISTS", "sweep_from_dict", "load_sweep"]

log = logging.getLogger(__name__)


class SweepError(InputProblems):
    """A sweep that cannot start (exit 2)."""


class SweepPolicy(BaseModel):
    """An outside policy a sweep evaluates on each of its scenarios: the options of ``lkbench eval --policy``."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    policy: str = Field(description="SPEC: a stable-baselines3 model file or package.module:factory")
    name: str | None = Field(default=None, description="the method name it is compared under")
    algo: str | None = None
    vecnormalize: str | None = None
    observation: str | None = Field(default=None, description="a factory's keys, e.g. lidar,pid, or none")
    seed: int = Field(default=0, ge=0, lt=EVAL_SEED_BASE, description="the seed it was trained with")

    @field_validator("policy")
    @classmethod
    def _spec_exists(cls, spec: str) -> str:
        if not Path(spec).is_file() and not is_factory(spec):
            raise ValueError(f"no such file {spec!r} (allowed: {ALLOWED_SPECS})")
        return spec

    @field_validator("vecnormalize")
    @classmethod
    def _statistics_exist(cls, path: str | None) -> str | None:
        if path is not None and not Path(path).is_file():
            raise ValueError(f"no such file {path!r} (allowed: the VecNormalize statistics saved in training)")
        return path

    @property
    def shown_name(self) -> str:
        return self.name or default_name(self.policy)


class SweepSpec(BaseModel):
    """What a sweep runs: the fields of a sweep YAML file, and of ``lkbench sweep``'s options."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    methods: list[str] = Field(default_factory=list, description="at least one of methods and policies")
    policies: list[SweepPolicy] = Field(default_factory=list, description="outside policies to evaluate")
    scenarios: list[str] = Field(min_length=1, description="shipped scenario names or scenario files")
    seeds: list[int] = Field(min_length=1)
    budget: str = "smoke"
    out: str
    steps: int | None = Field(default=None, ge=1, description="training steps (default: the budget's)")
    trials: int | None = Field(default=None, ge=1, description="evaluation trials (default: the budget's)")
    eval_scenarios: list[str] = Field(default_factory=list, description="also drive every trained run on these")
    eval_trials: int | None = Field(default=None, ge=1, description="trials on eval_scenarios (default: trials)")
    eval_trials_per_scenario: dict[str, Annotated[int, Field(ge=1)]] = Field(
        default_factory=dict, description="trials on some of eval_scenarios, by name (the others: eval_trials)"
    )
    train_levels: list[int | None] = Field(
        default_factory=lambda: list[int | None]([None]),
        min_length=1,
        description="on scenario families: runs on the first N training levels for each N (null: every level)",
    )
    eval_training_levels: bool = Field(
        default=False, description="on scenario families: also drive every run on its training levels"
    )
    workers: int = Field(default=1, ge=1, le=256)
    threads: int = Field(default=1, ge=1, description="cores each run may use (torch threads, evaluation processes)")
    backend: Literal["local", "ray"] = "local"
    address: str | None = Field(default=None, description="Ray cluster to join (default: start a local one)")
    compare: bool = True
    set: list[str] = Field(default_factory=list, description="--set KEY=VALUE overrides given to every run")

    @field_validator("methods")
    @classmethod
    def _known_methods(cls, methods: list[str]) -> list[str]:
        known = all_methods()
        unknown = [m for m in methods if m not in known]
        if unknown:
            raise ValueError(f"unknown method(s) {', '.join(unknown)} (allowed: {', '.join(known)})")
        return methods

    @model_validator(mode="after")
    def _something_to_run(self) -> SweepSpec:
        if not self.methods and not self.policies:
            raise ValueError("methods, policies: both empty (allowed: at least one method or outside policy)")
        names = [(p.shown_name, p.seed) for p in self.policies]
        clashes = sorted({name for name, seed in names if names.count((name, seed)) > 1 or name in all_methods()})
        if clashes:
            raise ValueError(
                f"policies: {', '.join(clashes)} named twice with one seed, or as a method (allowed: a name of "
                "their own for each, with name: ...)"
            )
        return self

    @model_validator(mode="after")
    def _trials_of_listed_scenarios(self) -> SweepSpec:
        unlisted = [name for name in self.eval_trials_per_scenario if name not in self.eval_scenarios]
        if unlisted:
            raise ValueError(
                f"eval_trials_per_scenario: {', '.join(unlisted)} not in eval_scenarios (allowed: "
                f"{', '.join(self.eval_scenarios) or 'none: eval_scenarios is empty'})"
            )
        return self

    @field_validator("seeds")
    @classmethod
    def _training_seeds(cls, seeds: list[int]) -> list[int]:
        bad = [s for s in seeds if not 0 <= s < EVAL_SEED_BASE]
        if bad:
            raise ValueError(f"seed(s) {bad} (allowed: 0..{EVAL_SEED_BASE - 1}; higher seeds are kept for evaluation)")
        return seeds

    @field_validator("budget")
    @classmethod
    def _known_budget(cls, budget: str) -> str:
        if budget not in BUDGETS:
            raise ValueError(f"{budget!r} (allowed: {', '.join(BUDGETS)})")
        return budget

    @field_validator("scenarios", "eval_scenarios")
    @classmethod
    def _scenario_files_exist(cls, scenarios: list[str]) -> list[str]:
        missing = [s for s in scenarios if not Path(s).is_file() and not (SCENARIO_DIR / f"{s}.yaml").is_file()]
        if missing:
            raise ValueError(f"no scenario file or shipped scenario {', '.join(missing)} (see `lkbench scenarios`)")
        return scenarios


LISTS = ("methods", "scenarios", "seeds", "eval_scenarios", "train_levels")
"""The sweep's lists: a name given twice would be run twice into one folder, so repeats are dropped."""


def sweep_from_dict(data: dict, source: str) -> SweepSpec:
    """Validate a sweep; raises :class:`SweepError` with one ``SOURCE: field: problem (allowed)`` line each.

    A method, scenario or seed listed twice is kept once, with a note in the log.
    """
    data = dict(data)
    for key in LISTS:
        values = data.get(key)
        if isinstance(values, list):
            unique = list(dict.fromkeys(map(_hashable, values)))
            if len(unique) < len(values):
                repeated = sorted({str(v) for v in unique if values.count(v) > 1})
                log.info("%s: %s: %s listed more than once; each is run once", source, key, ", ".join(repeated))
                data[key] = unique
    try:
        return SweepSpec.model_validate(data)
    except ValidationError as exc:
        raise SweepError(format_errors(exc, source, SweepSpec)) from None


def _hashable(value):
    # YAML may give a mapping or list where a name belongs; validation reports it, dedup must not crash.
    return value if isinstance(value, (str, int, float, bool, type(None))) else repr(value)


def load_sweep(path: Path, overrides: dict | None = None) -> SweepSpec:
    """A sweep YAML file, with ``overrides`` (the command line's options) on top, validated."""
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise SweepError([f"{path}: file not found"]) from None
    except yaml.YAMLError as exc:
        raise SweepError([f"{path}: not valid YAML: {exc}".replace("\n", " ")]) from None
    if not isinstance(data, dict):
        raise SweepError([f"{path}: a sweep file is a mapping of fields (methods, scenarios, seeds, ...)"])
    return sweep_from_dict({**data, **(overrides or {})}, str(path))
