"""``evaluate``: the observer on simulated recordings against their truth files."""

from __future__ import annotations

import io
import json
from pathlib import Path

import pytest

from ebike_viz.evaluate import EvaluationError, evaluate_recording, run_evaluate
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
