"""`lkbench report`: a comparison's page from compare's record and files (every table sortable, every figure,
the findings with their verdicts, the provenance, nothing loaded from elsewhere), refusals in one line, each
method's trial 0 beside pid's (`--clips`); and the page opened in a real browser (headless chromium: skipped
where there is none)."""

import json
import shutil
import subprocess
from html.parser import HTMLParser

import imageio.v2 as imageio
import pandas as pd
import pytest
import torch
import yaml

import lkbench
from lkbench.cli import main
from lkbench.clips import CLIPS_DIR, _agent_of, _driver, read_clips
from lkbench.compare import RECORD, RECORD_FORMAT, compare
from lkbench.plan import plan_run
from lkbench.report import PAGE
from lkbench.runner import execute_run
from lkbench.shipped_agents import AgentCard
from tests.test_compare import _full_comparison
from tests.test_runner import TINY

CHROMIUM = next((found for name in ("chromium", "chromium-browser") if (found := shutil.which(name))), None)


class _Page(HTMLParser):
    """What a page references and how its tables are built."""

    def __init__(self, text: str):
        super().__init__()
        self.images: list[str] = []
        self.videos: list[str] = []
        self.links: list[str] = []
        self.scripts: list[dict] = []
        self.tables: list[list[list[tuple[str, dict]]]] = []
        """Each sortable table's rows, each row's cells as (text, attributes)."""
        self.verdicts: list[str] = []
        self._cell: tuple[str, dict] | None = None
        self._verdict = False
        self.feed(text)

    def handle_starttag(self, tag, attrs):
        attrs = dict(attrs)
        if tag == "img":
            self.images.append(attrs["src"])
        elif tag == "video":
            self.videos.append(attrs["src"].split("#")[0])  # its media fragment (#t=...) picks the frame shown
        elif tag == "a":
            self.links.append(attrs["href"])
        elif tag in ("script", "link"):
            self.scripts.append(attrs)
        elif tag == "table" and "sortable" in attrs.get("class", ""):
            self.tables.append([])
        elif tag == "tr":
            self.tables[-1].append([])
        elif tag in ("td", "th"):
            self._cell = ("", attrs)
        elif tag == "span" and "verdict" in attrs.get("class", ""):
            self._verdict = True

    def handle_data(self, data):
        if self._cell is not None:
            self._cell = (self._cell[0] + data, self._cell[1])
        if self._verdict:
            self.verdicts.append(data)
            self._verdict = False

    def handle_endtag(self, tag):
        if tag in ("td", "th") and self._cell is not None:
            self.tables[-1][-1].append(self._cell)
            self._cell = None


@pytest.fixture(scope="module")
def full(tmp_path_factory):
    """Every method of the paper on two scenarios (synthetic runs), compared; the folder above holds the runs."""
    return _full_comparison(tmp_path_factory.mktemp("full"))


def test_compare_records_its_groups_files_and_provenance_for_the_page(full):
    report, tmp_path = full, full.out.parent
    record = json.loads((report.out / RECORD).read_text())
    assert record["format"] == RECORD_FORMAT and record["lkbench"] == lkbench.__version__
    assert record["command"] == ["lkbench", "compare", "runs", "--out", "out"] and record["run_folders"] == 13
    assert record["files"] == [path.name for path in report.written] and record["files"][-2:] == ["summary.md", RECORD]
    groups = {(g["method"], g["scenario"]): g for g in record["groups"]}
    ppo = groups[("ppo", "curved-traffic")]
    assert ppo["seeds"] == [0, 1] and ppo["budget"] == "quick" and ppo["steps_trained"] == 8192
    # Relative to the comparison's folder: the record holds wherever the two move together.
    assert [(report.out / run).resolve() for run in ppo["runs"]] == [tmp_path / "runs" / f"ppo-{s}" for s in (0, 1)]
    assert groups[("pid", "curved-traffic")]["label"] == "pid (reference: oracle)"
    summary = (report.out / "summary.md").read_text()
    assert "lkbench run --method blip-fuseppo" in record["commands"]
    assert all(command in summary for command in record["commands"])
    assert record["machines"]["runs_on"] == {"not recorded": 13}  # the synthetic runs record no machine
    assert all(f"- {machine}: {n} run(s)" in summary for machine, n in record["machines"]["runs_on"].items())
    assert [row["method"] for row in record["wall_time"]["rows"]] == [
        g["method"] for g in record["groups"] if g["scenario"] == "curved-traffic"
    ]


def test_the_page_shows_every_figure_and_table_sortable_and_the_findings_verdicts(full, capsys):
    report = full
    assert main(["report", str(report.out)]) == 0
    assert f"wrote {report.out / PAGE}" in capsys.readouterr().out
    text = (report.out / PAGE).read_text()
    page = _Page(text)
    record = json.loads((report.out / RECORD).read_text())
    assert sorted(page.images) == sorted(name for name in record["files"] if name.endswith(".png"))
    assert len(page.images) == 7  # training curves, pid and reward ablations, steering, safety, generalisation, quality
    for target in page.images + page.links:
        assert target.startswith("#") or (report.out / target).is_file(), target
    # Self-contained: an inline style and script, nothing fetched from elsewhere.
    assert page.scripts == [{}] and "http://" not in text and "https://" not in text

    tables = [name for name in record["files"] if name.endswith(".csv")]
    scenarios = pd.read_csv(report.out / "generalisation_curved-traffic.csv").scenario.nunique()
    # one table per CSV, the generalisation and end-reason ones once per scenario driven on, the group,
    # wall-time ones
    assert len(page.tables) == len(tables) + 2 * (scenarios - 1) + 2
    assert all(len(row) == len(table[0]) for table in page.tables for row in table)
    csv = pd.read_csv(report.out / "table_curved-traffic.csv").set_index("method")
    heading, *rows = page.tables[0]
    rmse = {cells[0][0]: cells[[text for text, _ in heading].index("RMSE (m)")] for cells in rows}
    assert float(rmse["ppo"][1]["data-sort"]) == csv.rmse_m["ppo"] == pytest.approx(0.125)
    # ppo's two seeds drive at 0.1 and 0.15 m: their mean, and the interval of two resampled seeds spans both.
    assert rmse["ppo"][0] == "0.125 [0.100, 0.150]"
    assert rmse["pid (reference: oracle)"][0] == "0.010 [0.010, 0.010]"  # one seed at 0.01 m

    verdicts = pd.read_csv(report.out / "claims_curved-traffic.csv").verdict.tolist()
    assert [v for v in page.verdicts if not v[0].isdigit()][: len(verdicts)] == verdicts
    assert "<code>lkbench compare runs --out out</code>" in text  # how the comparison is remade, and the page
    assert f"this page, from the folder's files: <code>lkbench report {report.out}</code>" in text


@pytest.mark.parametrize(
    "damage, needle",
    [
        ("none", "not a comparison: no comparison.json (allowed: a folder lkbench compare wrote"),
        ("file", "safety_curved-traffic.png missing, which comparison.json names"),
        ("format", "format 'lkbench-comparison/0' (allowed: lkbench-comparison/1"),
    ],
)
def test_a_folder_that_is_not_a_whole_comparison_is_refused_in_one_line(full, tmp_path, capsys, damage, needle):
    out = tmp_path / "comparison"
    shutil.copytree(full.out, out)
    record = out / RECORD
    if damage == "none":
        record.unlink()
    elif damage == "file":
        (out / "safety_curved-traffic.png").unlink()
    else:
        record.write_text(json.dumps({**json.loads(record.read_text()), "format": "lkbench-comparison/0"}))
    (out / PAGE).unlink(missing_ok=True)
    assert main(["report", str(out)]) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("lkbench report: ") and needle in lines[0], captured.err
    assert not (out / PAGE).exists()


def test_report_refuses_a_missing_folder_and_replace_without_clips(tmp_path, capsys):
    assert main(["report", str(tmp_path / "nowhere")]) == 2
    assert "no such folder" in capsys.readouterr().err
    assert main(["report", str(tmp_path), "--replace"]) == 2
    assert "--replace: only with --clips" in capsys.readouterr().err


@pytest.fixture(scope="module")
def tiny_comparison(tmp_path_factory):
    """A ppo run and a pid run on the tiny scenario (smoke budget), compared, with its page and clips."""
    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("report")
    for method, overrides in (("ppo", ["n_steps=32", "batch_size=32", "n_epochs=1"]), ("pid", [])):
        plan = plan_run(method, TINY, steps=32, seed=0, device="cpu", eval_trials=2, overrides=overrides)
        execute_run(plan, root / "runs" / method, show_progress=False)
    out = compare([root / "runs"], root / "comparison").out
    assert main(["report", str(out), "--clips"]) == 0
    return out


def test_clips_drive_each_methods_trial_0_beside_pids(tiny_comparison):
    clips = read_clips(tiny_comparison)
    assert clips is not None and clips["skipped"] == []
    [clip] = clips["clips"]
    assert (clip["method"], clip["seed"], clip["file"]) == ("ppo", 0, f"{CLIPS_DIR}/tiny__ppo.mp4")
    assert clip["driver"] == "../runs/ppo/model.zip"
    # The drive is the evaluation's logged trial 0, on this machine, and so is pid's.
    episodes = {
        m: pd.read_parquet(tiny_comparison.parent / "runs" / m / "eval_episodes.parquet") for m in ("ppo", "pid")
    }
    for side, method in (("left", "ppo"), ("right", "pid")):
        assert clip[side]["repeats_log"] is True
        assert clip[side]["end_reason"] == episodes[method].end_reason.iloc[0]
    frames = imageio.mimread(tiny_comparison / clip["file"])
    longest = max(int(e.steps.iloc[0]) for e in episodes.values()) + 1  # the reset's frame, then every step's
    assert len(frames) == clip["frames"] == longest
    height, width, _ = frames[0].shape
    assert width == 2 * 128 + 4 and height > 128  # two 32 px cameras drawn at 4x, under their labels
    page = _Page((tiny_comparison / PAGE).read_text())
    assert page.videos == [clip["file"]]
    assert "summary.md" in page.links
    assert all(link.startswith("#") or (tiny_comparison / link).is_file() for link in page.links)


def test_clips_are_made_again_only_with_replace(tiny_comparison, capsys):
    assert main(["report", str(tiny_comparison), "--clips"]) == 2
    error = capsys.readouterr().err
    assert (
        "lkbench report: --clips: " in error
        and "already holds clips.json (allowed: another folder, or --replace" in error
    )


def test_a_method_is_driven_by_the_shipped_agent_of_its_run_else_by_a_model_in_its_folder(tiny_comparison, tmp_path):
    run = tiny_comparison.parent / "runs" / "ppo"
    config = yaml.safe_load((run / "config.yaml").read_text())
    card = AgentCard(tmp_path / "card.json", dict(config))  # a card holds its run's configuration
    assert _agent_of(config, {"mine": card}) is card
    assert _agent_of({**config, "seed": 1}, {"mine": card}) is None  # another run's agent
    copy = tmp_path / "runs" / "ppo"
    shutil.copytree(run, copy)
    (copy / "model.zip").unlink()
    group = {"runs": ["runs/ppo"]}
    assert _driver(tmp_path, group, {}) == (None, "no model.zip in its run folders and no shipped agent of its runs")
    assert _driver(tmp_path, {"runs": ["runs/gone"]}, {}) == (
        None,
        "its run folders are not where the comparison found them",
    )


@pytest.mark.skipif(CHROMIUM is None, reason="no chromium on PATH (CI installs Debian's: apt-get install chromium)")
def test_the_page_loads_in_a_real_browser_with_every_figure_and_clip_and_no_console_error(tiny_comparison, tmp_path):
    url = (tiny_comparison / PAGE).resolve().as_uri()
    browser = [CHROMIUM, "--headless", "--disable-gpu", "--no-sandbox", "--no-first-run", "--mute-audio"]
    browser += [f"--user-data-dir={tmp_path / 'profile'}", "--enable-logging=stderr", "--v=0"]
    # The DOM once the page's scripts ran and its media loaded (virtual time: no waiting on the wall clock).
    dom = subprocess.run(
        [*browser, "--virtual-time-budget=10000", "--dump-dom", url], capture_output=True, text=True, timeout=60
    )
    assert dom.returncode == 0, dom.stderr[-2000:]
    page = _Page(dom.stdout)
    assert page.images and page.videos
    states = _media_states(dom.stdout)
    assert states and all(state == "loaded" for state in states), states
    assert 'class="broken"' not in dom.stdout
    # The page logs nothing unless a figure or clip failed, and the browser logs every uncaught error.
    assert "CONSOLE" not in dom.stderr, [line for line in dom.stderr.splitlines() if "CONSOLE" in line]

    shot = tmp_path / "page.png"
    done = subprocess.run(
        [*browser, f"--screenshot={shot}", "--window-size=1280,2000", url], capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 0 and "CONSOLE" not in done.stderr, done.stderr[-2000:]
    pixels = imageio.imread(shot)
    assert pixels.shape[:2] == (2000, 1280) and pixels.std() > 20  # not a blank page


def _media_states(dom: str) -> list[str]:
    """The ``data-state`` the page's script gave each figure and clip (``missing`` where it gave none)."""

    class Media(HTMLParser):
        def __init__(self):
            super().__init__()
            self.states: list[str] = []

        def handle_starttag(self, tag, attrs):
            if tag in ("img", "video"):
                self.states.append(dict(attrs).get("data-state", "missing"))

    parser = Media()
    parser.feed(dom)
    return parser.states
