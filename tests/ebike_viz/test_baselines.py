"""The AHRS baselines (``ebike_viz.baselines``) behind the estimator seam.

They need the ``eval`` extra (``ahrs``, ``imufusion``); CI installs ``.[test]``
only, and then these tests are skipped, saying so.
"""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import pytest

from ebike_viz.baselines import BASELINES, available_baselines
from ebike_viz.config import Config
from ebike_viz.datasets import load_repoimu
from ebike_viz.estimators.base import estimator_names, make_estimators
from ebike_viz.evaluate import evaluate_dataset, run_evaluate

REPOIMU = Path(__file__).resolve().parents[2] / "recordings" / "real" / "repoIMU.csv"
NEEDS = "needs the eval extra (pip install -e '.[eval]'): {} is not installed"


def _need(name: str) -> None:
    if name not in available_baselines():
        pytest.skip(NEEDS.format(BASELINES[name][0]))


def test_registered_exactly_when_installed() -> None:
    names = set(estimator_names())
    for name in BASELINES:
        assert (name in names) == (name in available_baselines())


@pytest.fixture(scope="module")
def repoimu():
    return load_repoimu(REPOIMU)


@pytest.mark.parametrize("name", list(BASELINES))
def test_chunks_and_restarts(name: str, repoimu) -> None:
    _need(name)
    n = 1500
    rec = _Slice(repoimu, n)
    whole = make_estimators([name], Config())[0].process(rec)
    est = make_estimators([name], Config())[0]
    parts = [est.process(_Slice(repoimu, b, a)) for a, b in ((0, 7), (7, 700), (700, n))]
    for field in ("roll_rad", "pitch_rad", "gravity_mps2"):
        got = np.concatenate([getattr(p, field) for p in parts])
        np.testing.assert_allclose(got, getattr(whole, field), rtol=0, atol=1e-12)
    assert whole.restart[0] and not whole.restart[1:].any()
    # attitude only: the rest is NaN; ĝ is 1 g in the paper frame, still ≈ (−g, 0, 0)
    for field in ("yaw_rate_radps", "accel_mps2", "speed_mps", "a_lpf_mps2"):
        assert np.isnan(getattr(whole, field)).all()
    np.testing.assert_allclose(np.linalg.norm(whole.gravity_mps2, axis=1), 9.80665, rtol=1e-9)
    assert whole.gravity_mps2[0, 0] < -9.7
    # a reboot (new segment) restarts the filter; reset() does too
    seg = _Slice(repoimu, n, segment_from=900)
    out = make_estimators([name], Config())[0].process(seg)
    assert out.restart[[0, 900]].all() and out.restart.sum() == 2
    est.reset()
    assert est.process(_Slice(repoimu, 20)).restart[0]


def test_scores_on_repoimu_match_the_libraries() -> None:
    # default gains; the figures of the libraries' own batch runs (docs/estimators.md)
    want = {"madgwick": (0.427, 0.685), "mahony": (0.408, 0.667), "fusion": (0.611, 0.723)}
    names = [n for n in want if n in available_baselines()]
    if not names:
        pytest.skip(NEEDS.format("ahrs or imufusion"))
    result = evaluate_dataset(REPOIMU, estimators=names)
    for name in names:
        got = result.estimators[name]
        assert got["roll"].rms == pytest.approx(want[name][0], abs=0.005), name
        assert got["pitch"].rms == pytest.approx(want[name][1], abs=0.005), name


def test_baseline_beside_paper_and_improved_in_json() -> None:
    _need("madgwick")
    out = io.StringIO()
    run_evaluate(REPOIMU, as_json=True, stdout=out,
                 estimators=["paper", "improved", "madgwick"])
    doc = json.loads(out.getvalue())
    assert list(doc["estimators"]) == ["paper", "improved", "madgwick"]
    assert set(doc["estimators"]["madgwick"]) == {"roll", "pitch"}


class _Slice:
    """Samples a:b of a recording as a chunk, optionally a reboot (new segment) at one index."""

    def __init__(self, rec, b: int, a: int = 0, *, segment_from: int | None = None) -> None:
        self.time_ns = rec.time_ns[a:b]
        self.accel_mps2 = rec.accel_mps2[a:b]
        self.gyro_radps = rec.gyro_radps[a:b]
        self.wheel_speed_mps = np.zeros(b - a)
        self.status = np.zeros(b - a, np.uint8)
        seg = np.zeros(b - a, np.int32)
        if segment_from is not None:
            seg[segment_from - a:] = 1
        self.segment = seg
