"""The engine's paired read (bench.run.motion ``_read_paired``) on every simulated rig: the
truth sensor's split reading begun ``BusCost.truth_start_at`` s into the encoders' read
measures at the instant the E/W encoder samples (its reading's ``t``, the driver's own stamp
of the device's sampling), and the pair costs ``BusCost.paired_read``: the two lines' wire
times side by side, not one after the other."""
from __future__ import annotations

from pathlib import Path

import pytest

from bench.run.motion import truth_start_at
from bench.run.rig import open_rig
from bench.scene.buscost import BusCost
from bench.scene.config import load_rig
from drivers.base import read_encoders

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("rig", ["sim", "sim-serial", "sim-can"])
def test_the_truth_sensor_measures_when_the_ew_encoder_samples(rig):
    cfg = load_rig(ROOT / "rigs" / f"{rig}.toml")
    cost = BusCost(cfg)
    with open_rig(cfg) as r:
        at = truth_start_at(r.truth, cfg)
        assert at is not None and at == cost.encoder_sample_at()[1] > 0.0
        clock = r.clock
        for _ in range(3):
            t0 = clock.now()
            r.truth.begin_read(t0 + at)
            rd = read_encoders([r.encoders["ns"], r.encoders["ew"]])
            truth = r.truth.end_read()
            assert truth.t == pytest.approx(rd[1].t, abs=1e-9), (truth.t - t0, rd[1].t - t0)
            # the truth reading's wire time, begun at `at`, outlasts the encoders' read
            assert clock.now() - t0 == pytest.approx(cost.paired_read(truth.x, truth.y), abs=1e-9)
            assert cost.paired_read(truth.x, truth.y) < cost.encoder_read() + cost.truth_read(truth.x, truth.y)
            clock.sleep(0.01)


def test_no_paired_read_without_a_sensor_that_splits():
    cfg = load_rig(ROOT / "rigs" / "sim.toml")
    assert truth_start_at(None, cfg) is None
    assert truth_start_at(object(), cfg) is None            # no ``splits``
    from unittest.mock import MagicMock
    assert truth_start_at(MagicMock(), cfg) is None         # ``splits`` a Mock, not True
