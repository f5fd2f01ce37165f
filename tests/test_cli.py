"""The command line as a user meets it: exit codes, clear errors, no tracebacks."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from orchestrator.cli import main
from workers.trajlog import TrajectoryWriter

import tests.service.stages  # noqa: F401  (registers the svctest kinds for validate)


@pytest.fixture
def experiment(tmp_path):
    (tmp_path / "base.yaml").write_text("name: cli\nstages:\n  count: {kind: svctest_count, items: 4}\n")
    path = tmp_path / "exp.yaml"
    path.write_text(textwrap.dedent("""
        extends: base.yaml
        stages:
          total: {kind: svctest_total, scale: 3}
        """))
    return path


def test_validate_prints_the_resolved_config_and_the_plan(experiment, capsys):
    assert main(["validate", str(experiment), "stages.count.items=5"]) == 0
    out = capsys.readouterr().out
    assert "items: 5" in out and "scale: 3" in out
    assert "# stages: count@" in out and "-> total@" in out


def test_overrides_may_follow_the_options_and_unknown_options_are_refused(experiment, capsys):
    assert main(["validate", str(experiment), "--sweep", "stages.total.scale=2,4", "stages.count.items=5"]) == 0
    out = capsys.readouterr().out
    assert out.count("items: 5") == 2 and out.count("# sweep point") == 2
    with pytest.raises(SystemExit) as e:
        main(["validate", str(experiment), "--bogus"])
    assert e.value.code == 2


def test_validate_names_file_line_and_key_of_a_mistake(experiment, tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("extends: exp.yaml\nstages:\n  total:\n    scale: many\n")
    assert main(["validate", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "bad.yaml:4" in err and "stages.total.scale" in err
    assert main(["validate", str(tmp_path / "missing.yaml")]) == 2
    assert "no such experiment file" in capsys.readouterr().err
    assert main(["validate", str(tmp_path)]) == 2
    assert "a directory, not an experiment file" in capsys.readouterr().err


def test_the_console_script_reports_errors_without_a_traceback(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nstages:\n  a: {kind: no_such_kind}\n")
    proc = subprocess.run([sys.executable, "-m", "orchestrator", "validate", str(bad)], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert "bad.yaml:3" in proc.stderr and "stages.a" in proc.stderr


def test_schema_is_json_schema_for_experiment_files(capsys):
    assert main(["schema"]) == 0
    schema = json.loads(capsys.readouterr().out)
    assert schema["$schema"].startswith("https://json-schema.org/")
    assert {"name", "stages", "extends", "sweep"} <= set(schema["properties"])


def _log(path, episodes=2, steps=3):
    rng = np.random.default_rng(0)
    with TrajectoryWriter(path, task="three_boxes", source="teacher") as w:
        for e in range(episodes):
            w.begin_episode(e, num_pickers=3, variant={"boxes": [0.1, 0.2, 0.3]})
            for _ in range(steps):
                w.observe(particles=rng.random((3, 3), dtype=np.float32), image=rng.integers(0, 255, (32, 32, 3), dtype=np.uint8))
                w.step(rng.uniform(-1, 1, 18), reward=-0.5, performance=-0.5, normalized_performance=0.25)
            w.observe(particles=rng.random((3, 3), dtype=np.float32), image=rng.integers(0, 255, (32, 32, 3), dtype=np.uint8))
            w.end_episode(performance=-0.1, normalized_performance=0.9)


def test_replay_summary_episode_and_video(tmp_path, capsys):
    path = tmp_path / "log.mcap"
    _log(path)
    assert main(["replay", str(path)]) == 0
    out = capsys.readouterr().out
    assert "/camera/rgb" in out and "/particles" in out
    assert main(["replay", str(path), "--topics"]) == 0
    assert "foxglove.RawImage" in capsys.readouterr().out
    assert main(["replay", str(path), "--episode", "1"]) == 0
    assert "0.25" in capsys.readouterr().out
    assert main(["replay", str(path), "--episode", "7"]) == 2
    assert capsys.readouterr().err.strip() == f"error: {path} has no episode 7 (it has 0-1)"
    video = tmp_path / "out.mp4"
    assert main(["replay", str(path), "--video", str(video)]) == 0
    assert video.stat().st_size > 0
    capsys.readouterr()
    assert main(["replay", str(path), "--video", str(tmp_path / "out.txt")]) == 2
    assert "cannot write the video" in capsys.readouterr().err
    assert main(["replay", str(path), "--video", str(video), "--fps", "0"]) == 2
    assert capsys.readouterr().err.strip() == f"error: {path}: fps must be at least 1, got 0"
    assert main(["replay", str(path), "--publish", "--speed", "0", "--connect", "tcp/127.0.0.1:1"]) == 2
    assert capsys.readouterr().err.strip() == "error: --speed must be above 0, got 0.0"  # without trying to connect
    garbage = tmp_path / "notes.mcap"
    garbage.write_text("not a log")
    assert main(["replay", str(garbage)]) == 2
    assert capsys.readouterr().err.strip() == f"error: {garbage} is not an MCAP file (it does not start with MCAP's magic bytes)"
    garbage.unlink()
    assert main(["replay", str(tmp_path)]) == 2  # a run's directory instead of one of its logs
    assert capsys.readouterr().err.strip() == f"error: {tmp_path} is a directory: give one MCAP file (it holds log.mcap)"


def test_replay_of_a_truncated_file_warns_and_reads_what_is_there(tmp_path, capsys):
    path = tmp_path / "log.mcap"
    _log(path, episodes=4)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.7)])
    assert main(["replay", str(cut)]) == 0
    out = capsys.readouterr().out
    assert "truncat" in out.lower()


def test_status_without_orchestrator_or_state_is_a_clear_error(tmp_path, capsys):
    code = main(["status", "--connect", "tcp/127.0.0.1:1", "--artifacts", str(tmp_path)])
    assert code == 3
    assert "no state database" in capsys.readouterr().err


def test_report_of_an_unknown_run_is_a_clear_error(tmp_path, capsys):
    assert main(["report", "nope", "--artifacts", str(tmp_path)]) == 2
    assert "no report for run nope" in capsys.readouterr().err


def test_an_artifact_root_or_state_database_that_cannot_be_used_is_a_clear_error(experiment, tmp_path, capsys):
    not_a_dir = tmp_path / "a_file"
    not_a_dir.write_text("")
    assert main(["run", str(experiment), "--artifacts", str(not_a_dir)]) == 2
    assert capsys.readouterr().err.strip() == f"error: artifact root {not_a_dir}: {not_a_dir} is a file, not a directory"
    assert main(["serve", "--artifacts", str(tmp_path / "art"), "--state-dir", str(not_a_dir)]) == 2
    assert capsys.readouterr().err.strip() == f"error: state directory: {not_a_dir} is a file, not a directory"

    garbage = bytes(range(256)) * 8
    db = tmp_path / "broken" / "state" / "orchestrator.sqlite"
    db.parent.mkdir(parents=True)
    db.write_bytes(garbage)
    assert main(["run", str(experiment), "--artifacts", str(tmp_path / "broken")]) == 2
    err = capsys.readouterr().err
    assert f"error: state database {db}: file is not a database" in err and "Traceback" not in err
    assert db.read_bytes() == garbage  # left as it was
