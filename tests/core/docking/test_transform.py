"""The Helmert transform itself: conventions, PROJ strings, published vectors, pyproj."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pyproj import Transformer

from core.docking.transform import (
    ARCSEC,
    CONVENTIONS,
    Helmert,
    angle_rates,
    angles_from_rotation,
    rotation_from_angles,
)
from core.errors import InputError
from core.geometry.rotations import skew


def pyproj_apply(text: str, points_mm: np.ndarray, direction: str = "FORWARD") -> np.ndarray:
    """Run a PROJ string through pyproj on points given in mm (PROJ works in metres)."""
    transformer = Transformer.from_pipeline(text)
    x, y, z = transformer.transform(*(points_mm.T / 1e3), direction=direction)
    return np.column_stack([x, y, z]) * 1e3


def random_helmert(rng, *, exact=True, convention="position_vector", angle_scale=1.0):
    angles = rng.uniform(-np.pi / 2.2, np.pi / 2.2, 3) * angle_scale
    if not exact:
        angles = rng.normal(scale=2e-5, size=3)
    return Helmert.from_parameters(
        rng.normal(scale=2e5, size=3),
        angles,
        rng.normal(scale=300.0),
        convention=convention,
        exact=exact,
    )


# ---------------------------------------------------------------- published vectors
def test_epsg_guidance_note_7_2_position_vector_example():
    """EPSG Guidance Note 7-2, §2.4.3.3 (method 9606), WGS 72 → WGS 84:
    tZ = +4.5 m, rZ = +0.554″, dS = +0.219 ppm; the note prints results to the centimetre."""
    h = Helmert.from_parameters(
        [0.0, 0.0, 4500.0], [0.0, 0.0, 0.554 * ARCSEC], 0.219, convention="position_vector"
    )
    source = np.array([3657660.66, 255768.55, 5201382.11]) * 1e3
    expected = np.array([3657660.78, 255778.43, 5201387.75]) * 1e3
    assert np.abs(h.apply(source) - expected).max() < 10.0  # 1 cm
    # The same transform written in the coordinate-frame convention flips the rotation sign.
    cf = Helmert.from_parameters(
        [0.0, 0.0, 4500.0], [0.0, 0.0, -0.554 * ARCSEC], 0.219, convention="coordinate_frame"
    )
    assert np.abs(cf.apply(source) - h.apply(source)).max() < 1e-6
    assert np.abs(h.inverse().apply(expected) - source).max() < 10.0


def test_proj_more_builtins_small_angle_coordinate_frame_case():
    """PROJ test/gie/more_builtins.gie, "A number of tests from PJ_helmert.c": the example
    from Lotti Jivall, "Simplified transformations from ITRF2008/IGS08 to ETRS89 for
    maritime applications" (coordinate frame, no +exact), tolerance 1 µm."""
    text = """proj=helmert convention=coordinate_frame
              x=0.67678    y=0.65495   z=-0.52827
              rx=-0.022742 ry=0.012667 rz=0.022704  s=-0.01070"""
    h = Helmert.from_proj(text)
    assert not h.exact
    source = np.array([3565285.00000000, 855949.00000000, 5201383.00000000]) * 1e3
    expected = np.array([3565285.41342351, 855948.67986759, 5201382.72939791]) * 1e3
    assert np.abs(h.apply(source) - expected).max() < 1e-3  # 1 µm


def test_proj_more_builtins_exact_case():
    """PROJ test/gie/more_builtins.gie: "a random point, transformed from ED50 to ETRS89
    using KMStrans2" (exact, coordinate frame), tolerance 1 µm. Its rotations (≈ 0.5″) are
    large enough that the small-angle matrix would miss by ≈ 30 µm, so this tests +exact."""
    text = """proj=helmert   exact    convention=coordinate_frame
              x=-081.0703    rx=-0.48488
              y=-089.3603    ry=-0.02436
              z=-115.7526    rz=-0.41321   s=-0.540645"""
    h = Helmert.from_proj(text)
    assert h.exact
    source = np.array([3494994.30120000, 1056601.97250000, 5212382.16660000]) * 1e3
    expected = np.array([3494909.84026368, 1056506.78938633, 5212265.66699761]) * 1e3
    assert np.abs(h.apply(source) - expected).max() < 1e-3
    small = Helmert.from_proj(text.replace("exact", ""))
    assert np.abs(small.apply(source) - expected).max() > 1e-2  # the distinction is real


# ---------------------------------------------------------------- pyproj agreement
@pytest.mark.parametrize("convention", CONVENTIONS)
@pytest.mark.parametrize("exact", [True, False])
def test_to_proj_agrees_with_pyproj_to_a_nanometre(convention, exact):
    rng = np.random.default_rng(7)
    points = rng.normal(scale=5e5, size=(200, 3)) + np.array([1.1e8, 9.7e7, 8.7e6])
    for _ in range(10):
        h = random_helmert(rng, exact=exact, convention=convention)
        for pipeline in (False, True):
            text = h.to_proj(convention, pipeline=pipeline)
            assert ("+exact" in text) == exact
            assert f"+convention={convention}" in text
            assert np.abs(pyproj_apply(text, points) - h.apply(points)).max() < 1e-6
            target = h.apply(points)
            back = pyproj_apply(text, target, "INVERSE")
            if exact:
                assert np.abs(back - h.inverse().apply(target)).max() < 1e-6


def test_table5_transform_exports_and_agrees_with_pyproj():
    """000 Table 5: 51° about Z (rad), K = 0.99880; translations in mm."""
    h = Helmert.from_parameters(
        [113526.6, 97152.5, 8704.9],
        [-0.0240148, -0.028201, 0.889006],
        (0.99880 - 1.0) * 1e6,
        convention="position_vector",
    )
    points = np.random.default_rng(1).uniform(-15000, 15000, size=(100, 3))
    for convention in CONVENTIONS:
        text = h.to_proj(convention)
        assert np.abs(pyproj_apply(text, points) - h.apply(points)).max() < 1e-6
        assert np.abs(Helmert.from_proj(text).apply(points) - h.apply(points)).max() < 1e-9


def test_proj_inverse_of_a_small_angle_string_matches_proj_which_transposes():
    rng = np.random.default_rng(3)
    points = rng.normal(scale=5e6, size=(50, 3))
    text = "+proj=helmert +x=10 +y=20 +z=30 +rx=3000 +ry=-2000 +rz=5000 +s=100 "
    text += "+convention=position_vector"
    ours = Helmert.from_proj(text + " +inv")
    assert np.abs(ours.apply(points) - pyproj_apply(text + " +inv", points)).max() < 1e-6
    # ... and it is not the exact inverse, which FieldCal's inverse() is.
    forward = Helmert.from_proj(text)
    assert np.abs(ours.apply(forward.apply(points)) - points).max() > 1.0
    assert np.abs(forward.inverse().apply(forward.apply(points)) - points).max() < 1e-6
    # PROJ's reverse of a small-angle helmert is itself one: it writes back as a string.
    assert np.abs(pyproj_apply(ours.to_proj(), points) - ours.apply(points)).max() < 1e-6


# ---------------------------------------------------------------- conventions
def test_position_vector_rotation_is_rx_ry_rz_and_coordinate_frame_its_transpose():
    a = np.array([0.3, -0.2, 0.9])
    Rx = np.array([[1, 0, 0], [0, np.cos(a[0]), -np.sin(a[0])], [0, np.sin(a[0]), np.cos(a[0])]])
    Ry = np.array([[np.cos(a[1]), 0, np.sin(a[1])], [0, 1, 0], [-np.sin(a[1]), 0, np.cos(a[1])]])
    Rz = np.array([[np.cos(a[2]), -np.sin(a[2]), 0], [np.sin(a[2]), np.cos(a[2]), 0], [0, 0, 1]])
    assert np.allclose(rotation_from_angles(a, "position_vector"), Rx @ Ry @ Rz, atol=1e-15)
    assert np.allclose(rotation_from_angles(a, "coordinate_frame"), (Rx @ Ry @ Rz).T, atol=1e-15)
    assert np.allclose(rotation_from_angles(a, "position_vector", exact=False), np.eye(3) + skew(a))
    # A positive rZ in the position-vector convention turns +X towards +Y (EPSG 9606).
    turned = rotation_from_angles([0, 0, 0.1], "position_vector") @ [1.0, 0, 0]
    assert turned[1] > 0


@settings(max_examples=200, deadline=None)
@given(
    st.tuples(st.floats(-3.1, 3.1), st.floats(-1.55, 1.55), st.floats(-3.1, 3.1)),
    st.sampled_from(CONVENTIONS),
)
def test_angles_round_trip_through_the_matrix(angles, convention):
    R = rotation_from_angles(angles, convention)
    back = angles_from_rotation(R, convention)
    assert np.allclose(rotation_from_angles(back, convention), R, atol=1e-13)
    assert np.allclose(back, angles, atol=1e-9)


@pytest.mark.parametrize("convention", CONVENTIONS)
def test_angle_rates_match_numerical_differentiation(convention):
    rng = np.random.default_rng(5)
    for _ in range(20):
        a = rng.uniform(-1.2, 1.2, 3)
        E = angle_rates(a, convention)
        R = rotation_from_angles(a, convention)
        h = 1e-6
        for k in range(3):
            step = np.zeros(3)
            step[k] = h
            dR = (
                rotation_from_angles(a + step, convention)
                - rotation_from_angles(a - step, convention)
            ) / (2 * h)
            W = dR @ R.T  # = [ε_k]×
            assert np.allclose([W[2, 1], W[0, 2], W[1, 0]], E[:, k], atol=1e-8)


def test_quaternion_axis_angle_and_small_rotation_precision():
    h = Helmert.from_parameters([0, 0, 0], [0, 0, 0.889006], convention="position_vector")
    w, x, y, z = h.quaternion
    assert w > 0
    assert abs(x) < 1e-15
    assert abs(y) < 1e-15
    assert np.isclose(2 * np.arctan2(z, w), 0.889006, atol=1e-15)
    assert np.isclose(h.rotation_angle, 0.889006, atol=1e-15)
    tiny = Helmert.from_parameters([0, 0, 0], [1e-9, -2e-9, 3e-9], convention="position_vector")
    assert np.allclose(tiny.angles(), [1e-9, -2e-9, 3e-9], rtol=1e-7, atol=0)


# ---------------------------------------------------------------- algebra
@settings(max_examples=100, deadline=None)
@given(st.integers(0, 2**32 - 1), st.booleans())
def test_inverse_and_composition_round_trip(seed, exact):
    rng = np.random.default_rng(seed)
    a = random_helmert(rng, exact=exact)
    b = random_helmert(rng)
    points = rng.normal(scale=2e4, size=(20, 3))
    assert np.abs(a.inverse().apply(a.apply(points)) - points).max() < 1e-6
    assert np.abs((a @ b).apply(points) - a.apply(b.apply(points))).max() < 1e-6
    assert np.abs((a @ a.inverse()).apply(points) - points).max() < 1e-6
    assert np.allclose(a.inverse().inverse().apply(points), a.apply(points), atol=1e-6)


def test_inverse_of_a_small_angle_transform_is_exact_not_a_transpose():
    h = Helmert.from_parameters(
        [1, 2, 3], [1e-3, -2e-3, 3e-3], 5, convention="position_vector", exact=False
    )
    points = np.random.default_rng(0).normal(scale=1e6, size=(10, 3))
    assert np.abs(h.apply_inverse(h.apply(points)) - points).max() < 1e-7
    transposed = (h.apply(points) - h.translation) @ h.rotation / h.scale
    assert np.abs(transposed - points).max() > 1.0  # what the exact inverse avoids
    with pytest.raises(InputError, match="small-angle"):
        h.inverse().to_proj()


def test_single_point_and_units():
    h = Helmert.from_parameters(
        [1000.0, -2000.0, 500.0], [0, 0, np.pi / 2], 10, convention="position_vector"
    )
    assert h.apply([1.0, 0.0, 0.0]).shape == (3,)
    assert np.allclose(h.apply([1000.0, 0, 0]), [1000.0, -2000 + 1000 * (1 + 1e-5), 500.0])
    assert np.allclose(h.translation_m, [1.0, -2.0, 0.5])
    assert np.isclose(h.scale_ppm, 10.0)
    assert np.allclose(h.matrix @ [1000.0, 0, 0, 1], [*h.apply([1000.0, 0, 0]), 1.0])


def test_covariance_propagation_through_inverse_matches_monte_carlo():
    rng = np.random.default_rng(9)
    h = random_helmert(rng)
    L = np.diag([1e-5] * 3 + [2.0] * 3 + [1e-5]) @ rng.normal(size=(7, 7)) / 3
    cov = L @ L.T
    h = Helmert(h.rotation, h.translation, h.scale, covariance=cov)
    samples = rng.multivariate_normal(np.zeros(7), cov, size=20000)
    from core.geometry.rotations import rodrigues

    inv_params = []
    for p in samples:
        R = rodrigues(p[:3]) @ h.rotation
        hi = Helmert(R, h.translation + p[3:6], h.scale + p[6]).inverse()
        dR = hi.rotation @ h.inverse().rotation.T
        inv_params.append(
            [
                dR[2, 1],
                dR[0, 2],
                dR[1, 0],
                *(hi.translation - h.inverse().translation),
                hi.scale - h.inverse().scale,
            ]
        )
    empirical = np.cov(np.array(inv_params).T)
    predicted = h.inverse().covariance
    s = np.sqrt(np.diag(predicted))
    assert np.abs(empirical / np.outer(s, s) - predicted / np.outer(s, s)).max() < 0.05


# ---------------------------------------------------------------- PROJ string parsing
def test_from_proj_reads_pipelines_towgs84_and_gie_spacing():
    plain = Helmert.from_proj(
        "+proj=helmert +x=1 +y=2 +z=3 +rx=1 +ry=2 +rz=3 +s=4 +convention=position_vector +exact"
    )
    pipe = Helmert.from_proj(
        "+proj=pipeline +step +proj=helmert +x=1 +y=2 +z=3 +rx=1 +ry=2 +rz=3 +s=4 "
        "+convention=position_vector +exact"
    )
    spaced = Helmert.from_proj(
        "proj=helmert convention = position_vector x = 1 y = 2 z = 3 rx = 1 ry = 2 rz = 3 "
        "s = 4 exact"
    )
    towgs = Helmert.from_proj("+proj=helmert +towgs84=1,2,3,1,2,3,4 +exact")
    for other in (pipe, spaced, towgs):
        assert np.allclose(other.matrix, plain.matrix, rtol=0, atol=1e-12)
    inv = Helmert.from_proj(
        "+proj=pipeline +inv +step +proj=helmert +x=1 +rz=3 +convention=position_vector +exact"
    )
    fwd = Helmert.from_proj("+proj=helmert +x=1 +rz=3 +convention=position_vector +exact")
    assert np.allclose(inv.matrix, fwd.inverse().matrix, atol=1e-12)
    # Rates that are zero are harmless.
    Helmert.from_proj("+proj=helmert +x=1 +dx=0 +t_epoch=2020")


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", "empty"),
        ("+proj=utm +zone=32", "exactly one"),
        ("+proj=helmert +rx=1", "convention"),
        ("+proj=helmert +rx=1 +convention=foo", "Unknown Helmert convention"),
        ("+proj=helmert +x=abc", "not a number"),
        ("+proj=helmert +x=nan", "finite"),
        ("+proj=helmert +x=1 +dx=0.1 +t_epoch=2000", "Time-dependent"),
        ("+proj=helmert +x=1 +theta=3", "2-D"),
        ("+proj=helmert +x=1 +transpose", "Unknown or unsupported"),
        ("+proj=helmert +towgs84=1,2", "3 or 7"),
        ("+proj=helmert +towgs84=1,2,3 +convention=coordinate_frame", "always position"),
        ("+proj=pipeline +step +proj=helmert +x=1 +step +proj=helmert +x=2", "exactly one"),
        ("+proj=helmert +x=1 +step", "outside"),
    ],
)
def test_from_proj_rejects_what_it_cannot_reproduce(text, message):
    with pytest.raises(InputError, match=message) as info:
        Helmert.from_proj(text)
    assert info.value.message


def test_invalid_transforms_are_refused():
    with pytest.raises(InputError, match="orthonormal"):
        Helmert(np.eye(3) * 1.01, np.zeros(3))
    with pytest.raises(InputError, match="reflection"):
        Helmert(np.diag([1.0, 1.0, -1.0]), np.zeros(3))
    with pytest.raises(InputError, match="positive"):
        Helmert(np.eye(3), np.zeros(3), scale=0.0)
    with pytest.raises(InputError, match="NaN"):
        Helmert(np.eye(3), [np.nan, 0, 0])
    with pytest.raises(InputError, match="convention"):
        Helmert.identity().angles("north_east")
