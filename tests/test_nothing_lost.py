"""Nothing lost, nothing overwritten: every command that writes refuses to replace a finished result or a
shipped file unasked, checks its output path before any work, and ends bad input in one line, exit 2."""

import json
import shutil
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from lkbench.cli import main
from lkbench.errors import InputError
from lkbench.output_paths import PACKAGE_DIR, check_output_file
from lkbench.plan import plan_run
from lkbench.policies import ActionBounds, _checked_action
from lkbench.run_folder import RunFolder
from lkbench.runner import execute_run
from lkbench.scenario import ScenarioError, scenario_from_dict, traffic_capacity
from lkbench.semantic.learned_weights import SHIPPED_FOLDER

TINY = scenario_from_dict(
    {
        "name": "tiny",
        "road": {"segments": [{"straight": {"length_m": 80}}]},
        "episode": {"duration_s": 2.0},
        "lidar": {"beams": 30},
    }
)
POLICIES = """
import numpy as np

def nan():
    return lambda obs: np.array([np.nan, 0.0])

def too_big():
    return lambda obs: np.array([50.0, 0.0])

def raising():
    def act(obs):
        raise ValueError("a bug of the policy's own")
    return act

def steady():
    return lambda obs: np.zeros(2)
"""


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """A finished ppo run (64 steps, 2 trials) and a finished pid run, on a short road."""
    root = tmp_path_factory.mktemp("finished")
    plan = plan_run(
        "ppo", TINY, steps=64, seed=0, eval_trials=2, device="cpu", overrides=["n_steps=32", "batch_size=32"]
    )
    execute_run(plan, root / "ppo", show_progress=False)
    execute_run(plan_run("pid", TINY, seed=0, eval_trials=2), root / "pid", show_progress=False)
    return root


def _one_line(capsys, *needles: str) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert all(needle in err for needle in needles), err
    return err


def _bytes(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.glob("eval*")) if p.is_file()}


def test_eval_of_a_finished_run_goes_beside_its_own_evaluation(finished, tmp_path, capsys):
    run = shutil.copytree(finished / "ppo", tmp_path / "ppo")
    own = _bytes(run)
    assert {"eval.json", "eval_steps.parquet", "eval_episodes.parquet"} <= set(own)
    assert main(["eval", str(run), "--trials", "1"]) == 0
    assert f"wrote {run / 'reevaluations' / 'eval-tiny-1trials.json'}" in capsys.readouterr().out
    assert _bytes(run) == own  # the run's own evaluation, byte for byte
    beside = json.loads((run / "reevaluations" / "eval-tiny-1trials.json").read_text())
    assert beside["trials"] == 1 and (run / "reevaluations" / "eval_steps-tiny-1trials.parquet").is_file()
    # The same re-evaluation again is refused, naming the way to replace.
    assert main(["eval", str(run), "--trials", "1"]) == 2
    _one_line(capsys, "already holds this re-evaluation (reevaluations/eval-tiny-1trials.json)", "--replace")
    # --replace makes the run's own evaluation again, explicitly.
    assert main(["eval", str(run), "--trials", "1", "--replace"]) == 0
    assert json.loads((run / "eval.json").read_text())["trials"] == 1


def test_eval_on_another_scenario_is_written_once_then_beside(finished, tmp_path, capsys):
    run = shutil.copytree(finished / "pid", tmp_path / "pid")
    other = tmp_path / "other.yaml"
    other.write_text(json.dumps({**TINY.to_dict(), "name": "tiny-b"}))
    assert main(["eval", str(run), "--scenario", str(other), "--trials", "2"]) == 0
    first = _bytes(run)
    assert "eval-tiny-b.json" in first
    assert main(["eval", str(run), "--scenario", str(other), "--trials", "1"]) == 0
    assert _bytes(run) == first
    assert (run / "reevaluations" / "eval-tiny-b-1trials.json").is_file()


def test_checkpoint_evaluations_of_other_trials_are_refused_before_any_work(finished, tmp_path, capsys):
    run = shutil.copytree(finished / "ppo", tmp_path / "ppo")
    assert main(["eval", str(run), "--checkpoints", "--trials", "1"]) == 0
    kept = (run / "checkpoints" / "eval-64.json").read_bytes()
    assert main(["eval", str(run), "--checkpoints", "--trials", "2"]) == 2
    _one_line(capsys, "evaluated with 1 trials, which --trials 2 would replace", "--trials 1 to go on, or --replace")
    assert (run / "checkpoints" / "eval-64.json").read_bytes() == kept
    assert main(["eval", str(run), "--checkpoints", "--trials", "2", "--replace"]) == 0
    assert json.loads((run / "checkpoints" / "eval-64.json").read_text())["trials"] == 2


@pytest.mark.parametrize(
    "out, needle",
    [
        (str(SHIPPED_FOLDER), "is inside the lkbench package"),
        ("{run}", "is inside the run folder"),
        ("/proc/lkbench-cannot/weights", "--out: cannot create or write /proc/lkbench-cannot"),
        ("{file}", "cannot create or write"),
    ],
    ids=["shipped weights", "run folder", "unwritable", "under a file"],
)
def test_captioner_training_refuses_its_output_before_rendering(finished, tmp_path, capsys, out, needle):
    shipped = {p.name: p.read_bytes() for p in SHIPPED_FOLDER.iterdir() if p.is_file()}
    assert {"card.json", "weights.pt"} <= set(shipped)
    (tmp_path / "a-file").write_text("x")
    started = time.perf_counter()
    code = main(["captioner", "train", "--out", out.format(run=finished / "pid", file=tmp_path / "a-file" / "w")])
    assert code == 2 and time.perf_counter() - started < 10  # refused, not rendered for minutes first
    _one_line(capsys, needle)
    assert {p.name: p.read_bytes() for p in SHIPPED_FOLDER.iterdir() if p.is_file()} == shipped
    assert not (finished / "pid" / "weights.pt").exists()


def test_captioner_training_does_not_replace_weights_unasked(tmp_path, capsys):
    (tmp_path / "weights.pt").write_bytes(b"earlier weights")
    assert main(["captioner", "train", "--out", str(tmp_path), "--frames", "1"]) == 2
    _one_line(capsys, f"--out: {tmp_path} already holds weights.pt", "--replace")
    assert (tmp_path / "weights.pt").read_bytes() == b"earlier weights"


@pytest.mark.parametrize(
    "argv",
    [
        ["scenario", "preview", "straight-clear", "-o", "{out}"],
        ["scenario", "reward-profile", "straight-clear", "-o", "{out}"],
        ["drive", "--scenario", "straight-clear", "--episodes", "1", "--video", "{out}"],
    ],
    ids=["preview", "reward-profile", "drive --video"],
)
@pytest.mark.parametrize("place", ["existing", "folder", "unwritable", "run folder", "package"])
def test_pictures_and_videos_check_their_path_first(finished, tmp_path, capsys, argv, place):
    suffix = ".mp4" if "--video" in argv else ".png"
    existing = tmp_path / f"earlier{suffix}"
    existing.write_bytes(b"earlier")
    out, needle = {
        "existing": (existing, "exists (allowed: a new file, or --replace to overwrite it)"),
        "folder": (tmp_path, "is a folder"),
        "unwritable": (Path(f"/proc/lkbench-no/x{suffix}"), "cannot create or write /proc/lkbench-no"),
        "run folder": (finished / "pid" / f"x{suffix}", "is inside the run folder"),
        "package": (PACKAGE_DIR / f"x{suffix}", "is inside the lkbench package"),
    }[place]
    assert main([part.format(out=out) for part in argv]) == 2
    _one_line(capsys, needle)
    assert existing.read_bytes() == b"earlier"
    assert not (finished / "pid" / f"x{suffix}").exists() and not (PACKAGE_DIR / f"x{suffix}").exists()


def test_a_preview_replaces_its_picture_only_when_asked(tmp_path, capsys):
    out = tmp_path / "p.png"
    out.write_bytes(b"earlier")
    assert main(["scenario", "preview", "straight-clear", "-o", str(out), "--replace"]) == 0
    assert out.read_bytes()[:4] == b"\x89PNG"


@pytest.fixture
def policies(tmp_path, monkeypatch):
    (tmp_path / "lk_test_policies.py").write_text(POLICIES)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.chdir(tmp_path)
    yield "lk_test_policies"
    sys.modules.pop("lk_test_policies", None)


@pytest.mark.parametrize(
    "factory, needle",
    [
        ("nan", "returned NaN for an observation"),
        ("too_big", "returned 50, outside the action space, for an observation"),
        ("raising", "raised ValueError: a bug of the policy's own on an observation"),
    ],
)
def test_a_policy_that_misbehaves_is_named_in_one_line_and_can_be_retried(policies, capsys, factory, needle):
    argv = ["eval", "--policy", f"{policies}:{factory}", "--scenario", "straight-clear", "--observation", "lidar"]
    argv += ["--trials", "1", "--out", "out"]
    assert main(argv) == 2
    _one_line(capsys, f"--policy {policies}:{factory}: {needle}")
    assert RunFolder("out").state() == "failed"
    assert main(argv) == 2  # the same command again starts over: the failed folder holds no result
    _one_line(capsys, needle)


def test_an_outside_policy_folder_is_replaced_only_when_asked(policies, tmp_path, capsys):
    argv = ["eval", "--policy", f"{policies}:steady", "--scenario", "straight-clear", "--observation", "lidar"]
    argv += ["--trials", "1", "--out", "out"]
    assert main(argv) == 0
    assert main(argv) == 2
    _one_line(capsys, "--out: out already holds a run (state: complete) (allowed: a new or empty folder or --replace)")
    assert main([*argv, "--replace"]) == 0
    Path("other").mkdir()
    (Path("other") / "notes.txt").write_text("mine")
    assert main([*argv[:-1], "other"]) == 2
    _one_line(capsys, "--out: other holds other files, not a run folder")
    assert (Path("other") / "notes.txt").read_text() == "mine"


def test_a_model_file_of_another_algorithm_is_one_line(finished, capsys):
    for algo in ("sac", "dqn"):
        argv = ["eval", "--policy", str(finished / "ppo" / "model.zip"), "--algo", algo, "--scenario", "straight-clear"]
        assert main([*argv, "--trials", "1", "--out", str(finished / f"as-{algo}")]) == 2
        _one_line(capsys, f"{finished / 'ppo' / 'model.zip'}: not a readable stable_baselines3:{algo.upper()} model")


def test_a_folder_being_worked_on_names_the_process_that_holds_it(tmp_path, capsys):
    out = tmp_path / "run"
    with RunFolder(out).lock() as mine:
        assert mine
        assert main(["run", "--method", "pid", "--scenario", "straight-clear", "--seed", "0", "--out", str(out)]) == 2
    line = _one_line(capsys, f"--out: {out} is being worked on by another process (pid ")
    assert "a sweep" not in line


def test_validate_refuses_traffic_that_a_reset_could_not_place(tmp_path, capsys):
    crowd = {**TINY.to_dict(), "name": "crowd", "traffic": {**TINY.to_dict()["traffic"], "vehicles": 50}}
    (tmp_path / "crowd.yaml").write_text(json.dumps(crowd))
    assert main(["scenario", "validate", str(tmp_path / "crowd.yaml")]) == 2
    # (2 lanes x (80 - 20) m - 2 x 15 m around the ego) / (2 x 12 m) = 3.75: a fourth car still finds room
    _one_line(capsys, "traffic.vehicles: 50 vehicles do not always fit on 80 m of road with 2 lane(s)", "at most 4 ")


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    length_m=st.floats(40.0, 400.0),
    lanes=st.integers(1, 4),
    seed=st.integers(0, 2**31 - 1),
    lane_changes=st.booleans(),
)
def test_whatever_validate_accepts_a_reset_places(length_m, lanes, seed, lane_changes):
    from lkbench.env import LaneKeepingEnv

    capacity = traffic_capacity(length_m, lanes)
    data = TINY.to_dict()
    data["road"] = {**data["road"], "lanes": lanes, "segments": [{"straight": {"length_m": length_m}}]}
    data["traffic"] = {**data["traffic"], "vehicles": min(capacity, 50), "lane_changes": lane_changes}
    data["ego"] = {**data["ego"], "start": "random"}
    env = LaneKeepingEnv(scenario_from_dict(data), sensors=[])
    try:
        env.reset(seed=seed)
        assert len(env.road.vehicles) == min(capacity, 50) + 1
    finally:
        env.close()
    if capacity < 50:
        with pytest.raises(ScenarioError, match="do not always fit"):
            scenario_from_dict({**data, "traffic": {**data["traffic"], "vehicles": capacity + 1}})


def test_a_sweep_is_checked_whole_before_its_first_run(tmp_path, capsys):
    out = tmp_path / "sweep"
    argv = ["sweep", "--methods", "pid,ppo", "--scenarios", "straight-clear", "--seeds", "0", "--out", str(out)]
    assert main([*argv, "--set", "scenario.traffic.vehicles=99"]) == 2
    err = capsys.readouterr().err
    assert "straight-clear__pid__seed0: --set: scenario.traffic.vehicles: 99 is out of range" in err
    assert "straight-clear__ppo__seed0:" in err and not out.exists()
    assert main([*argv, "--set", "learning_rate=fast"]) == 2
    assert "straight-clear__ppo__seed0: --set learning_rate:" in capsys.readouterr().err and not out.exists()


def test_show_prints_a_value_and_its_interval_to_one_precision(finished, capsys):
    assert main(["show", str(finished / "pid")]) == 0
    row = next(line for line in capsys.readouterr().out.splitlines() if line.startswith("| rmse_m |"))
    value, low, high = (
        float(x) for x in row.split("|")[2].replace("[", " ").replace("]", " ").replace(",", " ").split()
    )
    assert low <= value <= high


def test_an_internal_failure_is_one_line_and_exit_1(monkeypatch, capsys):
    import lkbench.cli.scenario as scenario_commands

    def broken(args):
        raise RuntimeError("a bug of lkbench's own")

    monkeypatch.setattr(scenario_commands, "_cmd_scenarios", broken)
    monkeypatch.delenv("LKBENCH_TRACEBACK", raising=False)
    assert main(["scenarios"]) == 1
    _one_line(capsys, "lkbench scenarios: internal error: RuntimeError: a bug of lkbench's own", "LKBENCH_TRACEBACK=1")


_ANSWERS = st.one_of(
    st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=0, max_size=4).map(np.array),
    st.lists(st.integers(-3, 3), min_size=2, max_size=2).map(np.array),
    st.text(max_size=3),
    st.none(),
    st.lists(st.lists(st.floats(-1, 1), max_size=3), max_size=3),
)


@settings(max_examples=200, deadline=None)
@given(answer=_ANSWERS)
def test_every_answer_of_a_policy_is_driven_or_refused_with_a_reason(answer):
    bounds = ActionBounds((2,), np.full(2, -1.0), np.full(2, 1.0))
    pair = _numeric_pair(answer)
    try:
        action = _checked_action(answer, bounds, None, "mine:make", "an observation")
    except InputError as exc:
        message = str(exc)
        assert message.startswith("--policy mine:make: returned ") and "\n" not in message
        if pair and np.isnan(np.asarray(answer, dtype=float)).any():
            assert "returned NaN" in message
        elif pair and np.isfinite(np.asarray(answer, dtype=float)).all():
            assert "outside the action space" in message
        return
    assert pair and action.shape == (2,) and np.all(np.abs(action) <= 1.0)


def _numeric_pair(answer) -> bool:
    """Whether ``answer`` is two numbers, the shape the action space asks for."""
    try:
        array = np.asarray(answer)
    except (ValueError, TypeError):
        return False
    return array.shape == (2,) and np.issubdtype(array.dtype, np.number)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    name=st.text(st.characters(codec="ascii", categories=["L", "N"]), min_size=1, max_size=8),
    suffix=st.sampled_from([".png", ".PNG", ".mp4", ".txt", ""]),
    where=st.sampled_from(["new", "existing", "folder", "under a file", "package"]),
)
def test_every_output_path_is_accepted_or_refused_in_one_line(tmp_path, name, suffix, where):
    base = tmp_path / "paths"
    base.mkdir(exist_ok=True)
    path = {
        "new": base / f"{name}{suffix}",
        "existing": base / f"e{name}{suffix}",
        "folder": base / f"d{name}{suffix}",
        "under a file": base / "a-file" / f"{name}{suffix}",
        "package": PACKAGE_DIR / f"{name}{suffix}",
    }[where]
    if where == "existing":
        path.write_bytes(b"x")
    if where == "folder":
        path.mkdir(exist_ok=True)
    (base / "a-file").write_text("x")
    try:
        check_output_file(path, "-o", (".png",))
    except InputError as exc:
        assert str(exc).startswith(f"-o: {path}") or str(exc).startswith("-o: cannot create or write")
        assert where != "new" or suffix.lower() != ".png"
        return
    assert where == "new" and suffix.lower() == ".png"


def _highway_env_ids() -> list[str]:
    import gymnasium as gym
    import highway_env  # noqa: F401  (registers highway-env's ids)

    ids = [name for name, spec in gym.registry.items() if "highway_env" in str(spec.entry_point)]
    assert len(ids) >= 20  # highway-env 1.12 registers 31
    return ids


@pytest.mark.parametrize("env_id", _highway_env_ids())
def test_the_sensors_and_captions_wrap_every_highway_env_environment_or_say_why_not(env_id):
    import warnings

    import gymnasium as gym

    from lkbench.wrappers import CaptionObservation, SensorObservation

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # highway-env's notes on older versions of an id
        base = gym.make(env_id)
    try:
        env = CaptionObservation(SensorObservation(base))
        observation, _ = env.reset(seed=0)
        for _ in range(3):
            observation, *_ = env.step(env.action_space.sample())
    except InputError as exc:  # a road the sensors cannot read: one line naming the piece
        assert "\n" not in str(exc) and "allowed" in str(exc), str(exc)
        return
    finally:
        base.close()
    assert {"image", "lidar", "pid", "semantic"} <= set(observation)


_SWEEP_FIELDS = st.fixed_dictionaries(
    {},
    optional={
        "methods": st.lists(st.sampled_from(["pid", "ppo", "nope", 3]), max_size=3),
        "scenarios": st.lists(st.sampled_from(["straight-clear", "missing", "", None]), max_size=2),
        "seeds": st.lists(st.integers(-2, 2_000_000), max_size=2),
        "budget": st.sampled_from(["smoke", "huge", 1]),
        "steps": st.integers(-1, 64),
        "trials": st.integers(-1, 3),
        "set": st.lists(
            st.sampled_from(
                ["learning_rate=1e-3", "learning_rate=x", "n_steps=0", "scenario.traffic.vehicles=99", "="]
            ),
            max_size=2,
        ),
        "workers": st.integers(0, 3),
        "unknown": st.just(1),
    },
)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(fields=_SWEEP_FIELDS)
def test_a_random_sweep_file_is_planned_or_refused_line_by_line_before_any_run(tmp_path, fields):
    from lkbench.sweep import SweepError, check_tasks, plan_tasks, sweep_from_dict

    out = tmp_path / f"sweep-{abs(hash(repr(fields)))}"
    try:
        spec = sweep_from_dict({**fields, "out": str(out)}, "sweep.yaml")
        check_tasks(spec, plan_tasks(spec))
    except SweepError as exc:
        assert exc.problems and all(line and "\n" not in line for line in exc.problems)
    assert not out.exists()


@pytest.mark.parametrize(
    "argv",
    [
        ["run", "--method", "pid", "--seed", "0", "--out", "{out}"],
        ["eval", "--policy", "baselines.classical:LaneKeepingAssistant", "--trials", "1", "--out", "{out}"],
    ],
    ids=["run", "eval --policy"],
)
def test_a_run_folder_in_the_package_is_refused_and_leaves_nothing_there(capsys, argv):
    before = sorted(p.name for p in PACKAGE_DIR.iterdir())
    assert main([part.format(out=PACKAGE_DIR / "mine") for part in argv]) == 2
    _one_line(capsys, "--out: ", "is inside the lkbench package")
    assert sorted(p.name for p in PACKAGE_DIR.iterdir()) == before  # not even a lock file beside it


def _strict_json(text: str):
    """``text`` parsed as strict JSON: Python's NaN and Infinity are refused, as jq and JavaScript refuse them."""

    def refuse(constant: str):
        raise AssertionError(f"not JSON: {constant}")

    return json.loads(text, parse_constant=refuse)


def test_results_are_strict_json_with_null_for_what_is_not_a_number(finished, tmp_path, capsys):
    # On an empty road no car is ahead: the leader metrics have no value.
    written = _strict_json((finished / "pid" / "eval.json").read_text(encoding="utf-8"))
    assert written["ttc_min_s"] is None and written["headway_min_s"] is None
    assert isinstance(written["rmse_m"], float)
    assert main(["show", str(finished / "pid")]) == 0
    row = next(line for line in capsys.readouterr().out.splitlines() if line.startswith("| ttc_min_s |"))
    assert row.split("|")[2].strip().startswith("-"), row
    road = tmp_path / "tiny.yaml"
    road.write_text(json.dumps(TINY.model_dump(mode="json", exclude_none=True)), encoding="utf-8")
    assert main(["drive", "--scenario", str(road), "--episodes", "1", "--json"]) == 0
    printed = _strict_json(capsys.readouterr().out)
    assert printed["ttc_min_s"] is None and isinstance(printed["rmse_m"], float)
