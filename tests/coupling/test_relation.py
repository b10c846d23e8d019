"""Tests of the (ε, δ) sub-simulation relation object (docs/method.md §5.3)."""

import numpy as np
import pytest

from subsim.coupling import Relation
from subsim.errors import ModelError

D2 = np.array([[2.0, 0.5], [0.5, 1.0]])


@pytest.mark.parametrize(
    "args, kwargs, match, argument",
    [
        ((-0.1, D2, 0.1), {}, "epsilon", "epsilon"),
        ((np.inf, D2, 0.1), {}, "epsilon", "epsilon"),
        ((0.1, [[1.0, 0.2], [0.0, 1.0]], 0.1), {}, "symmetric", "D"),
        ((0.1, [[1.0, 2.0], [2.0, 1.0]], 0.1), {}, "positive definite", "D"),
        ((0.1, np.ones((2, 3)), 0.1), {}, "dimensions of D", "D"),
        ((0.1, D2, 1.5), {}, r"delta must lie in \[0, 1\]", "delta"),
        ((0.1, D2, [[0.1, -0.1]]), {}, r"delta must lie in \[0, 1\]", "delta"),
        ((0.1, D2, [np.nan]), {}, "delta must be finite", "delta"),
        ((0.1, D2, 0.1), {"K": np.ones((1, 3))}, "dimensions of K", "K"),
        ((0.1, D2, 0.1), {"info": [1, 2]}, "info must be a mapping", "info"),
    ],
)
def test_constructor_invalid(args, kwargs, match, argument):
    with pytest.raises(ModelError, match=match) as info:
        Relation(*args, **kwargs)
    assert info.value.argument == argument


def test_attributes_are_read_only():
    rel = Relation(0.2, D2, np.full((3, 2), 0.1), K=np.ones((1, 2)))
    for arr in (rel.D, rel.delta, rel.K):
        assert not arr.flags.writeable
    assert rel.delta_max == pytest.approx(0.1)
    assert repr(rel) == "Relation(n=2, epsilon=0.2, delta 3x2, delta_max=0.1, K 1x2)"


def test_related_against_brute_force():
    rng = np.random.default_rng(0)
    rel = Relation(0.3, D2, 0.0)
    centers = rng.uniform(-0.5, 0.5, size=(400, 2))
    x = np.array([0.05, -0.1])
    expected = [(x - c) @ D2 @ (x - c) <= 0.09 for c in centers]
    mask = rel.related(x, centers)
    assert mask.dtype == bool
    np.testing.assert_array_equal(mask, expected)
    assert 0 < mask.sum() < len(centers)
    with pytest.raises(ModelError, match="dimensions of x"):
        rel.related([0.0, 0.0, 0.0], centers)


def test_compose_with_identity():
    grid = Relation(0.2, D2, np.array([[0.1, 0.2], [0.3, 0.9]]), K=np.ones((1, 2)))
    model = Relation.identity(2, np.array([[0.05], [0.2]]))
    both = grid.compose(model)
    assert both.epsilon == pytest.approx(0.2)
    np.testing.assert_allclose(both.delta, [[0.15, 0.25], [0.5, 1.0]])
    np.testing.assert_array_equal(both.D, grid.D)
    np.testing.assert_array_equal(both.K, grid.K)
    scalar = Relation(0.2, D2, 0.1).compose(Relation.identity(2, 0.3))
    assert scalar.delta.ndim == 0 and float(scalar.delta) == pytest.approx(0.4)


def test_compose_refuses():
    grid = Relation(0.2, D2, np.zeros((2, 2)))
    with pytest.raises(NotImplementedError, match="identity"):
        grid.compose(Relation(0.1, D2, 0.0))
    with pytest.raises(ModelError, match="dimensions"):
        grid.compose(Relation.identity(3, 0.0))
    with pytest.raises(ModelError, match="do not broadcast"):
        grid.compose(Relation.identity(2, np.zeros(3)))


def test_dict_roundtrip():
    rel = Relation(0.2, D2, 0.05, info={"source": "test"})
    back = Relation.from_dict(rel.to_dict())
    assert back.epsilon == rel.epsilon and float(back.delta) == 0.05 and back.info == rel.info
    big = Relation(0.2, D2, np.full((4, 3), 0.1))
    data = big.to_dict()
    assert data["delta"] is None and data["delta_shape"] == [4, 3]
    with pytest.raises(ModelError, match="pass delta"):
        Relation.from_dict(data)
    with pytest.raises(ModelError, match="shape"):
        Relation.from_dict(data, delta=np.zeros((3, 3)))
    np.testing.assert_array_equal(Relation.from_dict(data, delta=big.delta).delta, big.delta)


@pytest.mark.parametrize("with_K", [False, True])
def test_save_load(tmp_path, with_K):
    rng = np.random.default_rng(1)
    K = rng.normal(size=(1, 2)) if with_K else None
    rel = Relation(0.25, D2, rng.uniform(0, 1, size=(5, 2)), K=K, info={"r": [0.1, np.float64(2)]})
    rel.save(tmp_path / "rel")
    back = Relation.load(tmp_path / "rel")
    assert back.epsilon == rel.epsilon and back.info == {"r": [0.1, 2.0]}
    np.testing.assert_array_equal(back.D, rel.D)
    np.testing.assert_array_equal(back.delta, rel.delta)
    if with_K:
        np.testing.assert_array_equal(back.K, K)
    else:
        assert back.K is None
