"""The command line: figures as JSON, and one-line errors with a non-zero exit for bad input."""

import json
import os
import subprocess
import sys

import pytest


def run_cli(*args: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    return subprocess.run(
        [sys.executable, "-m", "dualmanip.cli", *args], capture_output=True, text=True, timeout=timeout, env=env
    )


def test_doctor_json_prints_figures_and_writes_contact_sheet(tmp_path):
    r = run_cli("doctor", "--json", "--out", str(tmp_path), "--ik-trials", "10")
    assert r.returncode == 0, r.stderr
    report = json.loads(r.stdout)
    assert report["problems"] == []
    assert report["physics_steps_per_s"] > 0
    assert set(report["render_ms"]) == {"wrist", "fixed"}
    assert report["ik_trials"] == 10
    assert (tmp_path / "doctor_cameras.png").stat().st_size > 10_000


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["reach", "1.9", "0.1", "0.2"], "the arm reaches"),
        (["reach", "nan", "0.1", "0.2"], "NaN"),
        (["reach", "0.5", "0", "--", "-0.1"], "below the table"),
        (["snapshot", "--camera", "wirst"], "Did you mean 'wrist'"),
        # the real backends, selected by name on run / bench / demo, missing here: how to configure each
        (["run", "-t", "block-placement", "--planner", "vlm"], "needs --vlm-model"),
        (
            [
                "bench",
                "-t",
                "block-placement",
                "--planner",
                "vlm",
                "--vlm-model",
                "m",
                "--vlm-url",
                "http://127.0.0.1:9/v1",
            ],
            "no VLM endpoint answers at http://127.0.0.1:9/v1",
        ),
        (["demo", "--segmenter", "sam3"], "set DUALMANIP_SAM3_PATH"),
        (["run", "-t", "block-placement", "--grasps", "anygrasp"], "DUALMANIP_ANYGRASP_DIR is not set"),
        (["run", "-t", "block-placement", "--grasps", "dexnet"], "Expected one of ('antipodal', 'anygrasp')"),
        (["insertion-check", "--offset", "3,0"], "give along,across,deeper in mm"),
        (["compare", "a.sqlite", "--method", "dualmanip"], "--method and --against go together"),
        (["insertion-check", "-t", "gpu-insertoin"], "unknown task 'gpu-insertoin'"),
        (["object", "add", "--mesh", "/nonexistent/duck.obj", "--name", "duck"], "does not exist"),
        (["object", "add", "--mesh", "x.obj", "--name", "duck", "--grasp-region", "1,2"], "cx,cy,cz,hx,hy,hz"),
        (["object", "remove", "nothing_here"], "unknown user object 'nothing_here'"),
        (["train", "--object", "duck"], "unknown object 'duck'"),
    ],
)
def test_bad_input_gives_one_line_and_nonzero_exit(args, message, tmp_path):
    r = run_cli(*args, "--out", str(tmp_path / "x.png")) if args[0] == "snapshot" else run_cli(*args)
    assert r.returncode != 0
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith("dualmanip: error:")
    assert message in lines[0]
    assert "Traceback" not in r.stderr


def test_reach_moves_the_arm_to_the_target():
    r = run_cli("reach", "0.5", "0.1", "0.2", "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["tracking_error_mm"] < 1.0


def test_corr_eval_rejects_an_unknown_contact_read_out_in_one_line():
    r = run_cli("corr-eval", "--object", "block-placement", "--transfer", "nearest")
    assert r.returncode != 0
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("dualmanip: error:"), r.stderr
    assert "unknown contact read-out 'nearest'" in lines[0]


def test_corr_eval_without_any_ground_truth_contacts_fails_in_one_line(monkeypatch):
    """When no seed gives ground-truth contacts (the oracle grasp closes on nothing), the benchmark says so
    instead of printing an empty report."""
    from dualmanip.errors import InvalidInputError
    from dualmanip.geometric.evaluation import evaluate as ev

    monkeypatch.setattr(ev, "make_sequences", lambda *a, **k: [])
    with pytest.raises(InvalidInputError, match="gives ground-truth contacts"):
        ev.evaluate(None, "toy-positioning", "single-change", range(1000, 1002))  # type: ignore[arg-type]


@pytest.mark.parametrize(
    "args, message",
    [
        (["--object", "fish"], "the 'oracle' segmenter exists only in simulation"),
        (["--object", "fish", "--segmenter", "sam3"], "set DUALMANIP_SAM3_PATH"),
        ([], "name the scene's objects"),
    ],
)
def test_live_without_its_setup_gives_one_line(args, message, tmp_path):
    r = run_cli("calibration", "--out", str(tmp_path / "cell.yaml"))
    assert r.returncode == 0, r.stderr
    cell = ["--calibration", str(tmp_path / "cell.yaml"), "--robot", "my_cell:make_robot"]
    r = run_cli("live", *cell, "--instruction", "put the fish in the bucket", *args)
    lines = r.stderr.strip().splitlines()
    assert r.returncode != 0 and len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert message in lines[0]
