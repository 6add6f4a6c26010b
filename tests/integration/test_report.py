"""A benchmark run's page (integration.report, common.page), on one small real run: pick_and_lift,
oracle + expert, two episodes, one disturbed episode that fails, and one that crashes in its worker
(a belief file that is not there: the worker's error path writes its episode file). The browser tests
drive headless Chromium (common.browser) through the page; they are skipped only where chromium,
its driver or Selenium is absent."""
from __future__ import annotations

import json
import re
import shutil
import time
from html.parser import HTMLParser
from pathlib import Path
from urllib.parse import unquote

import pytest

from common.seeds import CHAIN_VALIDATION
from integration import benchmark
from integration import report

TASK = "pick_and_lift"
PLAIN = "oracle+expert_replans3"
DISTURBED = "oracle+expert_replans0_disturb1"
CRASHED = benchmark.mode_name("oracle", "expert", 3, None, belief=True)
SEED = CHAIN_VALIDATION


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("report") / "bench"
    job = {"task": TASK, "seed": SEED, "grounding": "oracle", "policy": "expert", "replans": 3, "disturb": None,
           "belief": str(out / "no-such-belief.json"), "inspect": False, "mode": CRASHED, "range": "validation",
           "path": str(out / "episodes" / CRASHED / TASK / f"{SEED}.json")}
    assert benchmark._run_job(job)["cause"] == "error"
    common = ["--tasks", TASK, "--grounding", "oracle", "--policy", "expert", "--workers", "1", "--out", str(out)]
    assert benchmark.main(common + ["--episodes", "1", "--disturb", "after=1", "--replans", "0"]) == 0
    assert benchmark.main(common + ["--episodes", "2"]) == 0
    return out


def page_data(folder: Path) -> dict:
    text = (folder / "index.html").read_text()
    found = re.search(r'<script id="data" type="application/json">(.*?)</script>', text, re.S)
    return json.loads(found.group(1))


class Links(HTMLParser):
    def __init__(self):
        super().__init__()
        self.links = []

    def handle_starttag(self, tag, attrs):
        self.links += [v for k, v in attrs if k in ("href", "src") and v]


def every_link(folder: Path) -> list[str]:
    """Every link of the page: its tags' href and src, the rows' detail files, the details' src and href."""
    parser = Links()
    parser.feed((folder / "index.html").read_text())
    links = parser.links + [r["detail"] for r in page_data(folder)["rows"] if "detail" in r]
    for js in (folder / "page" / "details").glob("*.js"):
        sections = json.loads(re.fullmatch(r"tampilDetail\((.*?), (.*)\);\n", js.read_text(), re.S).group(2))
        for s in sections:
            links += [s["src"]] if "src" in s else []
            links += [h for _, h in s["items"]] if s["kind"] == "links" else []
    return links


def test_the_page_has_a_row_per_episode_and_the_crash(run):
    rows = page_data(run)["rows"]
    files = sorted((run / "episodes").glob("*/*/*.json"))
    assert len(rows) == len(files) == 4
    outcomes = {(r["mode"], r["seed"]): r["outcome"] for r in rows}
    assert outcomes == {(PLAIN, SEED): "success", (PLAIN, SEED + 1): "success", (DISTURBED, SEED): "failure",
                        (CRASHED, SEED): "error"}
    # the failure and the first success of each mode were rerun with a recording; the second success was not
    recorded = {(r["mode"], r["seed"]) for r in rows if r["recorded"]}
    assert recorded == {(PLAIN, SEED), (DISTURBED, SEED)}
    rerun = json.loads((run / "recordings" / DISTURBED / TASK / f"{SEED}.json").read_text())
    assert rerun["same"] and rerun["cause"] == "replans_exhausted"
    crash = json.loads((run / "recordings" / CRASHED / TASK / f"{SEED}.json").read_text())
    assert crash["cause"] == "error" and not crash["recording"]
    # the reruns wrote the logs the run did not keep (no --logs)
    assert (run / "logs" / DISTURBED / TASK / str(SEED) / "storyboard.png").is_file()
    assert not (run / "logs" / PLAIN / TASK / str(SEED + 1)).exists()
    runs = [json.loads(line) for line in (run / "episodes" / PLAIN / report.RUNS_FILE).read_text().splitlines()]
    assert len(runs) == 1 and runs[0]["command"].startswith("python -m integration.benchmark --tasks pick_and_lift")
    assert runs[0]["code"] and "CPUs" in runs[0]["machine"]


def test_every_link_is_relative_and_resolves_in_a_copy(run, tmp_path):
    copy = tmp_path / "elsewhere" / "copy"
    shutil.copytree(run, copy)
    links = every_link(copy)
    assert len(links) > 10
    for link in links:
        assert not re.match(r"^[a-z]+:|^/", link), link
        assert (copy / unquote(link.split("#")[0])).exists(), link


def test_the_detail_of_a_failure_has_its_actions_verdicts_and_disturbance(run):
    sections = json.loads(re.fullmatch(r"tampilDetail\((.*?), (.*)\);\n", next(
        (run / "page" / "details").glob(f"{DISTURBED}*.js")).read_text(), re.S).group(2))
    by_title = {s["title"]: s for s in sections}
    actions = by_title["Actions"]["rows"]
    assert [a[1] for a in actions] == ["(pick block1)"] and actions[0][2]["text"] == "done"
    events = [row[1] for row in by_title["Events"]["rows"]]
    assert "disturbance" in events and events[-1] == "end"
    assert by_title["Plans"]["rows"][0][4] == "(pick block1) (lift block1 marker1)"
    assert "Belief: doubtful atoms after each reading" not in by_title      # no belief in this mode: left out


def test_report_cli_rebuilds_and_compares(run, tmp_path, capsys):
    with pytest.raises(SystemExit) as done:
        report.main(["--help"])
    assert done.value.code == 0 and "comparison" in capsys.readouterr().out
    assert report.main([str(tmp_path / "nothing")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1
    assert report.main([str(run), "--out", str(tmp_path / "x")]) == 2
    before = page_data(run)["rows"]
    (run / "index.html").unlink()
    assert report.main([str(run)]) == 0
    assert page_data(run)["rows"] == before
    other = tmp_path / "other"                 # the same seeds without the undisturbed mode
    shutil.copytree(run, other)
    shutil.rmtree(other / "episodes" / PLAIN)
    assert report.main([str(run), str(other), "--out", str(tmp_path / "cmp")]) == 0
    rows = page_data(tmp_path / "cmp")["rows"]
    assert [(r["task"], r["seed"], r["outcome"]) for r in rows] == [(TASK, SEED, "changed")]
    assert report.main([str(run), str(tmp_path / "nothing")]) == 2


# --- in Chromium ---------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def browser():
    from common.browser import BrowserMissing, chromium
    try:
        with chromium(1280, 900) as b:
            yield b
    except BrowserMissing as err:
        pytest.skip(str(err))


def open_page(browser, folder: Path, key: str = ""):
    from urllib.parse import quote

    from common.browser import file_url
    browser.get(file_url(folder / "index.html", quote(key, safe="")))
    wait(browser, "return document.body.dataset.ready === '1'")


def wait(browser, script: str, seconds: float = 30.0, *args):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        value = browser.execute_script(script, *args)
        if value:
            return value
        time.sleep(0.1)
    raise AssertionError(f"not true within {seconds} s: {script}")


def visible_rows(browser) -> list[str]:
    return browser.execute_script("return [...document.querySelectorAll('#rows tbody tr')].map(t => t.dataset.key)")


def test_the_table_sorts_and_filters(browser, run):
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import Select
    open_page(browser, run)
    assert len(visible_rows(browser)) == 4
    browser.find_element(By.ID, "filter").send_keys("replans_exhausted")
    assert visible_rows(browser) == [f"{DISTURBED}/{TASK}/{SEED}"]
    browser.find_element(By.ID, "filter").clear()
    browser.execute_script("document.getElementById('filter').dispatchEvent(new Event('input'))")
    Select(browser.find_element(By.ID, "outcome")).select_by_visible_text("error")
    assert visible_rows(browser) == [f"{CRASHED}/{TASK}/{SEED}"]
    Select(browser.find_element(By.ID, "outcome")).select_by_visible_text("every outcome")
    header = [th for th in browser.find_elements(By.CSS_SELECTOR, "#rows th") if th.text == "seed"][0]
    header.click()
    header.click()                              # descending
    assert visible_rows(browser)[0] == f"{PLAIN}/{TASK}/{SEED + 1}"
    assert "4 of 4 shown" in browser.find_element(By.ID, "shown").text


def test_a_detail_shows_its_storyboard_and_its_recording_draws(browser, run):
    from selenium.webdriver.common.by import By

    from common.browser import distinct_colours
    open_page(browser, run)
    browser.find_element(By.CSS_SELECTOR, f"#rows tr[data-key='{DISTURBED}/{TASK}/{SEED}']").click()
    wait(browser, "const i = document.querySelector('#detail img'); return i && i.complete && i.naturalWidth > 0")
    assert "effects do not hold" in browser.find_element(By.ID, "detail").text or \
        "no longer reaches the goal" in browser.find_element(By.ID, "detail").text
    frame = browser.find_element(By.CSS_SELECTOR, "#detail iframe")
    browser.execute_script("arguments[0].scrollIntoView()", frame)
    browser.switch_to.frame(frame)
    wait(browser, "return document.querySelector('canvas') !== null")
    browser.switch_to.default_content()
    end, colours = time.monotonic() + 40, 0
    while time.monotonic() < end and colours < 200:    # the recording loads (a few MB), then draws the scene
        time.sleep(0.5)
        colours = distinct_colours(browser, frame)
    assert colours >= 200, f"the recording shows {colours} distinct colours (greys left out)"


def test_the_crashed_episode_renders_with_its_error(browser, run):
    from selenium.webdriver.common.by import By
    open_page(browser, run, f"{CRASHED}/{TASK}/{SEED}")
    crash = wait(browser, "return document.querySelector('#detail pre.bad')")
    text = browser.find_element(By.ID, "detail").text
    assert "Traceback" in crash.text and "BadInput" in crash.text and "no-such-belief.json" in text
    assert "none: the rerun crashed too" in text
    cell = browser.find_element(By.CSS_SELECTOR, f"#rows tr[data-key='{CRASHED}/{TASK}/{SEED}'] td.o")
    assert cell.text == "error"


def test_a_copy_of_the_run_folder_opens_from_its_own_path(browser, run, tmp_path):
    copy = tmp_path / "moved" / "bench"
    shutil.copytree(run, copy)
    open_page(browser, copy, f"{PLAIN}/{TASK}/{SEED}")
    src = wait(browser, "const i = document.querySelector('#detail img'); "
                        "return i && i.complete && i.naturalWidth > 0 && i.src")
    assert src.startswith(copy.resolve().as_uri())
    assert len(visible_rows(browser)) == 4


def test_a_detail_shows_the_beliefs_doubts_and_what_an_inspection_changed():
    """The events of a loop with a belief and an inspection (a grounder unsure of one cup's contents,
    as in tests/integration/test_belief_loop.py) give the detail its belief and inspection tables."""
    from integration.belief import BeliefModel
    from integration.inspection import InspectionConfig
    from integration.interfaces import ExpertExecutor, OracleGrounder
    from integration.loop import Episode, LoopConfig
    from planner import Atom
    from sim.cameras import CameraConfig
    from sim.tasks import get_task, settled_world

    class Unsure(OracleGrounder):
        def __init__(self, world, atom):
            super().__init__(world)
            self.atom, self.count = atom, 0

        def ground(self, observation, objects, references):
            probs = {a: 0.9 if v else 0.1 for a, v in super().ground(observation, objects, references).items()}
            if self.count == 0:
                probs[self.atom] = 0.5
            self.count += 1
            return probs

    task = get_task("pour_from_cup_to_cup")
    scene = task.scene(0)
    world = settled_world(scene, cameras=CameraConfig(width=64, height=64))
    cup = [o.name for o in scene.objects if o.kind == "cup"][1]
    events = []
    ep = Episode(world, task.name, task.goal(scene), task.objects(scene), Unsure(world, Atom("empty", cup)),
                 ExpertExecutor(0), LoopConfig(), seed=0, on_event=events.append, belief=BeliefModel(),
                 inspection=InspectionConfig())
    plan, _ = ep.plan_or_repair(ep.ground())
    assert ep.inspect(plan[0])
    by_title = {s["title"]: s for s in report.log_sections(events)}
    doubts = by_title["Belief: doubtful atoms after each reading"]["rows"]
    assert f"(empty {cup}) 0.50" in doubts[0][3]
    (look,) = by_title["Inspections"]["rows"]
    assert cup in look[1] and look[3] == "yes" and look[4].startswith(f"(empty {cup}) 0.50 -> ")
