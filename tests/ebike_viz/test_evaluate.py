"""``evaluate``: the estimators on simulated recordings against their truth files, and on real data."""

from __future__ import annotations

import io
import json
import subprocess
import sys
from pathlib import Path

import pytest

from ebike_viz.evaluate import EvaluationError, _json_safe, evaluate_recording, run_evaluate
from ebike_viz.sim import SimulationError, run_simulate

#: Error bounds (RMS) a faithful implementation of the paper meets on honest physics.
BOUNDS = {"roll": 1.0, "pitch": 0.5, "yaw_rate": 2.0, "accel": 1.0, "speed": 0.1,
          "motor_force": 20.0}


@pytest.fixture(scope="module")
def paper_mcap(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    folder = tmp_path_factory.mktemp("paper")
    out = folder / "paper.mcap"
    text = io.StringIO()
    assert run_simulate("paper", out=out, seed=1, stdout=text) == 0
    assert "wrote" in text.getvalue() and "rider pedal force RMS" in text.getvalue()
    return out, folder / "paper.truth.csv"


def test_paper_ride_accuracy(paper_mcap: tuple[Path, Path]) -> None:
    result = evaluate_recording(*paper_mcap)
    assert result.aligned_on == "fw_time_us"
    assert result.matched == result.samples > 20_000
    for name, bound in BOUNDS.items():
        assert result.observer[name].rms < bound, (name, result.observer[name])
    # the firmware's ESTIMATE frames are the same observer
    assert result.firmware["roll"].rms == pytest.approx(result.observer["roll"].rms, abs=0.01)


def test_table_and_json_output(paper_mcap: tuple[Path, Path]) -> None:
    table = io.StringIO()
    assert run_evaluate(*paper_mcap, stdout=table) == 0
    lines = table.getvalue().splitlines()
    assert "RMS error" in lines[1]
    assert [line.split()[0] for line in lines[2:8]] == list(BOUNDS)
    out = io.StringIO()
    assert run_evaluate(*paper_mcap, as_json=True, skip_s=10, stdout=out) == 0
    doc = json.loads(out.getvalue())
    assert set(doc["observer"]) == set(BOUNDS)
    assert doc["skip_s"] == 10 and doc["scored"] < doc["matched"]
    assert {"rms", "max", "mean", "unit"} <= set(doc["observer"]["pitch"])


def test_faulty_commute_capture_still_scores(tmp_path: Path) -> None:
    out = tmp_path / "commute.bin"
    run_simulate("commute", out=out, rate_hz=100, seed=2, duration_s=120,
                 faults=["drop=0.01,flip=1e-5,garbage,wrap,reboot,disconnect"], stdout=io.StringIO())
    result = evaluate_recording(out, tmp_path / "commute.truth.csv")
    assert result.bridge["reboots"] == 1 and result.bridge["lost_frames"] > 0
    assert result.matched == result.samples  # every sample that arrived found its truth row
    for name, bound in BOUNDS.items():
        assert result.observer[name].rms < bound, (name, result.observer[name])


def test_truth_without_fw_time_aligns_on_t_s(paper_mcap: tuple[Path, Path], tmp_path: Path) -> None:
    recording, truth = paper_mcap
    lines = truth.read_text().splitlines()
    header = lines[0].split(",")
    keep = [i for i, name in enumerate(header) if name != "fw_time_us"]
    slim = tmp_path / "slim.csv"
    slim.write_text("\n".join(",".join(row.split(",")[i] for i in keep) for row in lines) + "\n")
    result = evaluate_recording(recording, slim)
    assert result.aligned_on == "t_s" and result.matched == result.samples
    assert result.observer["pitch"].rms == pytest.approx(
        evaluate_recording(recording, truth).observer["pitch"].rms)


def test_bad_inputs_are_one_line_errors(paper_mcap: tuple[Path, Path], tmp_path: Path) -> None:
    recording, truth = paper_mcap
    other = tmp_path / "other.bin"
    run_simulate("standstill", out=other, duration_s=8, seed=9, assist_mode="off",
                 faults=["wrap"], stdout=io.StringIO())  # another clock: no time in common
    cases = [
        (tmp_path / "missing.mcap", truth, "no such file"),
        (recording, tmp_path / "missing.csv", "does not exist"),
        (other, truth, "same simulation"),
    ]
    bad_csv = tmp_path / "bad.csv"
    bad_csv.write_text("time,roll\n1,2\n")
    cases.append((recording, bad_csv, "lacks the column"))
    short = tmp_path / "short.bin"
    run_simulate("standstill", out=short, duration_s=3, seed=9, assist_mode="off",
                 stdout=io.StringIO())
    cases.append((short, tmp_path / "short.truth.csv", "lower --skip"))
    for rec, tru, message in cases:
        with pytest.raises(EvaluationError) as info:
            evaluate_recording(rec, tru)
        assert message in str(info.value) and "\n" not in str(info.value)


def test_unwritable_or_wrong_outputs_fail_before_simulating(tmp_path: Path) -> None:
    with pytest.raises(SimulationError, match=r"must end in \.bin"):
        run_simulate("paper", out=tmp_path / "ride.csv")
    with pytest.raises(SimulationError, match="does not exist"):
        run_simulate("paper", out=tmp_path / "no" / "ride.bin")
    with pytest.raises(SimulationError, match="is a folder"):
        (tmp_path / "dir.bin").mkdir()
        run_simulate("paper", out=tmp_path / "dir.bin")


# -- real data: the data set carries its truth ------------------------------------------------

ROOT = Path(__file__).resolve().parents[2]
REAL = ROOT / "recordings" / "real"
REPOIMU = REAL / "repoIMU.csv"
BROAD = REAL / "broad_10_undisturbed_slow_translation_A.mat"


def _evaluate_json(*args: str) -> dict:
    proc = subprocess.run([sys.executable, "-m", "ebike_viz", "evaluate", *args, "--json"],
                          capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)  # exactly one JSON object, or this raises


@pytest.mark.parametrize(("path", "name", "bounds"), [
    # (paper roll, paper pitch, improved roll, improved pitch) RMS upper bounds, degrees
    (REPOIMU, "RepoIMU", (0.6, 0.9, 0.6, 0.8)),
    (BROAD, "BROAD trial 10", (5.0, 5.0, 1.0, 0.6)),
])
def test_real_data_without_truth_file(path: Path, name: str, bounds: tuple) -> None:
    doc = _evaluate_json(str(path.relative_to(ROOT)))
    assert doc["dataset"] == name and doc["aligned_on"] == "dataset"
    assert list(doc["estimators"]) == ["paper", "improved"]  # the default
    assert doc["missing"] == ["yaw_rate", "accel", "speed", "motor_force"]
    notes = " ".join(doc["notes"])
    assert "wheel speed 0 and not stale" in notes and "identity mount" in notes
    assert doc["samples"] >= doc["matched"] >= doc["scored"] > 5000
    paper, improved = doc["estimators"]["paper"], doc["estimators"]["improved"]
    assert set(paper) == set(improved) == {"roll", "pitch"}
    got = (paper["roll"]["rms"], paper["pitch"]["rms"], improved["roll"]["rms"],
           improved["pitch"]["rms"])
    assert all(0.05 < g < b for g, b in zip(got, bounds, strict=True)), got
    for stats in (paper, improved):
        for q in ("roll", "pitch"):
            assert stats[q]["unit"] == "deg"
            assert stats[q]["rms"] <= stats[q]["max"] < 20.0
    if name.startswith("BROAD"):  # the held-out data set: improved is far better there
        assert improved["roll"]["rms"] < paper["roll"]["rms"] / 2
        assert improved["pitch"]["rms"] < paper["pitch"]["rms"] / 2


def test_real_data_table_says_how_it_was_fed() -> None:
    out = io.StringIO()
    assert run_evaluate(REPOIMU, stdout=out, estimators=["improved"]) == 0
    text = out.getvalue()
    assert "RepoIMU, real data with its own truth" in text
    assert "not scored, the truth lacks them: yaw_rate, accel, speed, motor_force" in text
    assert "wheel speed 0 and not stale" in text and "identity mount" in text
    assert [line.split()[0] for line in text.splitlines()[2:4]] == ["roll", "pitch"]


def test_real_data_errors(paper_mcap: tuple[Path, Path], tmp_path: Path) -> None:
    recording, truth = paper_mcap
    with pytest.raises(EvaluationError, match="needs --truth"):
        run_evaluate(recording, stdout=io.StringIO())
    with pytest.raises(EvaluationError, match="not a RepoIMU CSV"):
        run_evaluate(truth, stdout=io.StringIO())  # a simulator truth CSV on its own
    with pytest.raises(EvaluationError, match="no such file"):
        run_evaluate(tmp_path / "missing.mat", stdout=io.StringIO())
    bad = tmp_path / "bad.mat"
    bad.write_bytes(b"not a mat file")
    with pytest.raises(EvaluationError, match="BROAD") as info:
        run_evaluate(bad, stdout=io.StringIO())
    assert "\n" not in str(info.value)


def test_json_has_null_for_nan() -> None:
    assert _json_safe({"a": float("nan"), "b": [1.0, float("inf")], "c": "x"}) == {
        "a": None, "b": [1.0, None], "c": "x"}


def test_report_refuses_a_path_too(tmp_path: Path) -> None:
    from ebike_viz.cli import main

    assert main(["evaluate", str(REPOIMU), "--report", str(tmp_path)]) == 2
    assert main(["evaluate"]) == 2
