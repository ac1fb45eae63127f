"""Feature sets: shapes, values, and the per-observation path equal to the vectorised one."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from unvail_model import PAPER
from unvail_model.policy import Observation
from unvail_model.samples import Samples, expert_samples
from unvail_policy import FEATURE_SETS, Featurizer, PolicyError, feature_spec, featurize

SMALL = PAPER.replace(events_per_frame=300)


@pytest.fixture(scope="module")
def samples() -> Samples:
    return expert_samples(SMALL, [0], 2)


def _observation(s: Samples, i: int) -> Observation:
    return Observation(tuple(int(v) for v in s.queue_lengths[i]),
                       tuple(int(v) for v in s.ue_sectors[i]), int(s.uav_sector_before[i]),
                       int(s.active_ue[i]), int(s.event[i]))


@pytest.mark.parametrize("name, dim", [("paper", 5), ("full", 5 * 200 + 5)])
def test_feature_shapes(samples: Samples, name: str, dim: int) -> None:
    spec = feature_spec(name, 5)
    assert spec.dim == dim == len(spec.layout)
    x = featurize(samples, name)
    assert x.shape == (len(samples), dim) and x.dtype == np.float32


def test_paper_features_are_centred_queue_lengths(samples: Samples) -> None:
    x = featurize(samples, "paper")
    assert np.array_equal(x, samples.queue_lengths.astype(np.float32) - 100.0)


def test_full_features_are_a_thermometer_code_and_the_active_ue(samples: Samples) -> None:
    x = featurize(samples, "full")
    layout = feature_spec("full", 5).layout
    assert layout[:2] == ("queue_length[0]>=1", "queue_length[0]>=2")
    assert layout[199:201] == ("queue_length[0]>=200", "queue_length[1]>=1")
    assert layout[999:1001] == ("queue_length[4]>=200", "active_ue[0]")
    therm = x[:, :1000].reshape(len(samples), 5, 200)
    assert set(np.unique(therm)) <= {0.0, 1.0}
    # the code's sum is the queue length, and it is monotone: ones first, then zeros
    assert np.array_equal(therm.sum(2), samples.queue_lengths.astype(np.float32))
    assert (np.diff(therm, axis=2) <= 0).all()
    first = samples.active_ue < 0
    assert first.sum() == 1 and not x[first, 1000:].any()
    later = ~first
    assert np.array_equal(x[later, 1000:].argmax(1), samples.active_ue[later])
    assert np.array_equal(x[later, 1000:].sum(1), np.ones(later.sum(), dtype=np.float32))


def test_full_code_edges() -> None:
    f = Featurizer(feature_spec("full", 2, 4), queue_limit=4, sector_count=36)
    x = f.encode(np.array([[0, 4], [1, 3]]), np.array([-1, 1]))
    assert x.tolist() == [[0, 0, 0, 0, 1, 1, 1, 1, 0, 0], [1, 0, 0, 0, 1, 1, 1, 0, 0, 1]]
    obs = Observation((4, 0), (0, 1), 0, 0, 5)
    assert f.observation(obs).tolist() == [1, 1, 1, 1, 0, 0, 0, 0, 1, 0]
    with pytest.raises(PolicyError, match="made for queues of 4 packets, not 200"):
        Featurizer(feature_spec("full", 2, 4), queue_limit=200, sector_count=36)


@pytest.mark.parametrize("name", FEATURE_SETS)
def test_observation_path_equals_vectorised(samples: Samples, name: str) -> None:
    f = Featurizer(feature_spec(name, 5), queue_limit=200, sector_count=36)
    x = f.samples(samples)
    for i in range(0, len(samples), 7):
        assert np.array_equal(f.observation(_observation(samples, i)), x[i]), i
    one = featurize(_observation(samples, 3), name, queue_limit=200, sector_count=36)
    assert np.array_equal(one, x[3])


def test_feature_errors(samples: Samples) -> None:
    with pytest.raises(PolicyError, match="unknown feature set 'raw'; choose one of paper"):
        feature_spec("raw", 5)
    with pytest.raises(PolicyError, match="observation has 4 queue lengths"):
        Featurizer(feature_spec("full", 5), queue_limit=200, sector_count=36).observation(
            Observation((1, 2, 3, 4), (0, 1, 2, 3), 0, -1, 0))
    with pytest.raises(PolicyError, match="made for 4 UEs"):
        Featurizer(feature_spec("full", 4), queue_limit=200, sector_count=36).samples(samples)


def test_importing_unvail_policy_does_not_import_torch() -> None:
    code = ("import sys, unvail_policy; p = unvail_policy.make_policy('expert'); "
            "unvail_policy.make_policy('max_queue'); "
            "assert 'torch' not in sys.modules, 'torch imported'; print('ok')")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=False)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"


@pytest.mark.parametrize("name", FEATURE_SETS)
def test_transposed_code_equals_rows(samples: Samples, name: str) -> None:
    f = Featurizer(feature_spec(name, 5), queue_limit=200, sector_count=36)
    out = np.full((f.spec.dim, len(samples)), 7.0, dtype=np.float32)
    f.encode_transposed(samples.queue_lengths, samples.active_ue, out)
    assert np.array_equal(out, f.samples(samples).T)
