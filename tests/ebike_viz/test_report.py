"""The accuracy report (``ebike-viz evaluate --report DIR``) on small data sets.

The plots need matplotlib (the ``eval`` extra); without it the report tests
are skipped, saying so, and the one-line error is checked instead.
"""

from __future__ import annotations

import builtins
import importlib.util
from pathlib import Path

import pytest

from ebike_viz.config import Config
from ebike_viz.report import (
    DataSet,
    ReportError,
    _pyplot,
    _score_real,
    _score_sim,
    markdown,
    run_datasets,
    targets,
    write_report,
)

REAL = Path(__file__).resolve().parents[2] / "recordings" / "real"
HAVE_MPL = importlib.util.find_spec("matplotlib") is not None


def _small() -> list[DataSet]:
    return [
        DataSet("short ride", False, False, "scenario `paper`, 25 s at 100 Hz, seed 3",
                _score_sim("paper", seed=3, duration_s=25, rate_hz=100), 10.0, plot=True),
        DataSet("RepoIMU", True, True, "`recordings/real/repoIMU.csv`",
                _score_real(REAL / "repoIMU.csv"), 5.0, plot=True),
    ]


@pytest.mark.skipif(not HAVE_MPL, reason="needs the eval extra (pip install -e '.[eval]'): "
                                         "matplotlib is not installed")
def test_report_writes_markdown_and_plots(tmp_path: Path) -> None:
    md, pngs, _ = write_report(tmp_path, estimators=["paper", "improved"],
                                     datasets=_small(), command="ebike-viz evaluate --report DIR")
    text = md.read_text(encoding="utf-8")
    assert md == tmp_path / "accuracy.md"
    for piece in ("| data set | estimator | roll ° | pitch ° | yaw rate °/s | accel m/s² | force N |",
                  "| short ride (held out) | improved |", "| RepoIMU (tuning) | paper |",
                  "    ebike-viz evaluate --report DIR", "## Targets", "tuning", "held out",
                  "wheel speed is 0 and **not stale**", "identity mount",
                  "![short-ride.png](accuracy/short-ride.png)"):
        assert piece in text, piece
    assert [p.name for p in pngs] == ["short-ride.png", "repoimu.png"]
    for p in pngs:
        assert p.parent == tmp_path / "accuracy"
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 20_000
    assert str(tmp_path) not in text  # no machine paths in the report


def test_targets_from_the_figures() -> None:
    results = run_datasets(_small(), config=Config(), estimators=["paper", "improved"])
    items = targets(results)
    assert [t.what.split(" on ")[1] for t in items] == [
        "roll RMS", "pitch RMS", "yaw rate RMS", "accel RMS", "force RMS", "roll RMS", "pitch RMS"]
    # no AHRS baseline ran: the real-data targets are not measured rather than held or missed
    assert [t.held for t in items[5:]] == [None, None] and "madgwick" in items[5].margin
    s = results[0].stats
    ratio = s["paper"]["yaw_rate"].rms / s["improved"]["yaw_rate"].rms
    assert items[2].held == (ratio >= 2.0) and f"{ratio:.3f}×" in items[2].figure
    text = markdown(results, estimators=["paper", "improved"], command="x", plots=[],
                    skip_s=None)
    assert "targets hold, 2 not measured." in text and "## Roll and pitch error" not in text


def test_missing_matplotlib_is_one_line(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    real_import = builtins.__import__

    def no_mpl(name, *args, **kwargs):
        if name == "matplotlib" or name.startswith("matplotlib."):
            raise ImportError(name)
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_mpl)
    with pytest.raises(ReportError, match=r"matplotlib: pip install -e '\.\[eval\]'") as info:
        _pyplot()
    assert "\n" not in str(info.value)
    with pytest.raises(ReportError):
        write_report(tmp_path, datasets=[])  # before any scoring
