"""Transducer arrays, presets and constants."""

import numpy as np
import pytest

from acouman.array import AcousticConstants, TransducerArray
from acouman.errors import ConfigError

from .conftest import TOL_FIELD


def test_default_array_is_16x16_centred_at_10mm_pitch():
    a = TransducerArray.acouman16()
    assert a.n == 256
    assert np.allclose(a.positions.mean(axis=0), 0.0)
    xs = np.unique(np.round(a.positions[:, 0], 9))
    assert len(xs) == 16 and np.allclose(np.diff(xs), 0.010)
    assert np.allclose(a.normals, [0, 0, 1])
    assert a.enabled.all()


def test_2019_preset_follows_the_published_order():
    a = TransducerArray.aa4cc2019()
    i = np.arange(64)
    assert np.allclose(a.positions[:, 0], -0.035 + 0.010 * (i // 8))
    assert np.allclose(a.positions[:, 1], -0.035 + 0.010 * (i % 8))


def test_wavenumber_matches_the_2019_rig():
    assert AcousticConstants().wavenumber == pytest.approx(732.733, abs=TOL_FIELD["wavenumber_quoted"])


def test_custom_geometry_normalises_normals():
    a = TransducerArray([[0, 0, 0], [0.01, 0, 0]], normals=[[0, 0, 2], [0, 1, 1]])
    assert np.allclose(np.linalg.norm(a.normals, axis=1), 1.0)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"positions": [[0, 0]]}, "shape"),
        ({"positions": [[0, 0, np.nan]]}, "NaN"),
        ({"positions": [[0, 0, 0]], "normals": [[0, 0, 0]]}, "zero length"),
        ({"positions": [[0, 0, 0]], "enabled": [False]}, "disabled"),
        ({"positions": [[0, 0, 0]], "enabled": [True, True]}, "entries"),
    ],
)
def test_bad_geometry_is_refused(kwargs, message):
    with pytest.raises(ConfigError, match=message):
        TransducerArray(**kwargs)


@pytest.mark.parametrize("field", ["P0", "radius", "frequency", "speed_of_sound"])
def test_constants_must_be_positive(field):
    with pytest.raises(ConfigError, match=field):
        AcousticConstants(**{field: -1.0})


def test_unknown_preset():
    with pytest.raises(ConfigError, match="unknown array preset"):
        TransducerArray.preset("nope")
