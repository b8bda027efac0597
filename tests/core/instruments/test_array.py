"""Receiver array: validation and the 000 Table 2 frame."""

import numpy as np
import pytest

from core.errors import GeometryError, InputError
from core.instruments.array import ReceiverArray, table2_frame
from core.scenes.seed000 import SEED000_ARRAY, random_rotation, seed000_array


def test_seed000_array_is_already_in_its_table2_frame():
    array = seed000_array()
    np.testing.assert_allclose(array.in_table2_frame().positions, array.positions, atol=1e-9)
    assert array.names == ("P0", "P1", "P2", "P3", "P4", "P5")
    assert array.warnings == ()


def test_table2_frame_is_recovered_from_any_measuring_frame():
    table = np.array(list(SEED000_ARRAY.values()))
    rng = np.random.default_rng(5)
    R = random_rotation(rng)
    t = rng.normal(scale=5000, size=3)
    measured = table @ R.T + t
    probe = t  # the probe (origin of Table 2) measured in the same frame
    array = ReceiverArray.from_measured(measured, probe, tuple(SEED000_ARRAY))
    np.testing.assert_allclose(array.positions, table, atol=1e-9)
    # The axis definitions in the words of 000: P0 on the z axis, P1 in the xz plane, x > 0.
    assert abs(array.positions[0, 0]) < 1e-9
    assert abs(array.positions[0, 1]) < 1e-9
    assert abs(array.positions[1, 1]) < 1e-9
    assert array.positions[1, 0] > 0
    Rf, _tf = table2_frame(measured, probe)
    np.testing.assert_allclose(Rf @ Rf.T, np.eye(3), atol=1e-14)
    assert np.linalg.det(Rf) == pytest.approx(1.0)


def test_too_few_receivers():
    with pytest.raises(InputError, match="at least 3"):
        ReceiverArray(np.array([[0, 0, -100.0], [100, 0, -100]]))


def test_collinear_receivers():
    with pytest.raises(GeometryError, match="one line"):
        ReceiverArray(np.array([[0, 0, -100.0], [0, 0, -200], [0, 0, -300]]))


def test_duplicated_receiver():
    with pytest.raises(GeometryError, match=r"0\.000 mm apart"):
        ReceiverArray(np.array([[0, 0, -100.0], [50, 0, -200], [50, 0, -200], [0, 70, -100]]))


def test_coplanar_receivers_warn_but_are_accepted():
    array = ReceiverArray(
        np.array([[0, 0, -100.0], [100, 0, -100], [0, 100, -100], [80, 60, -100]])
    )
    assert array.is_coplanar
    assert any("one plane" in w for w in array.warnings)


def test_bad_values():
    with pytest.raises(InputError, match="NaN"):
        ReceiverArray(np.array([[0, 0, np.nan], [100, 0, -100], [0, 100, -100]]))
    with pytest.raises(InputError, match=r"\(N, 3\)"):
        ReceiverArray(np.zeros((4, 2)))
    with pytest.raises(InputError, match="unique"):
        ReceiverArray(np.array([[0, 0, -100.0], [100, 0, -100], [0, 100, -50]]), ("a", "a", "b"))
