"""Properties every barycentric family must have, on regular and irregular polygons."""

import numpy as np
import pytest

from retarget.coordinates import (
    FAMILIES,
    THREE_POINT_EXPONENT,
    barycentric_coordinates,
    edges_cross,
    gamma_coordinates,
    regular_polygon,
    signed_area,
)

RNG = np.random.default_rng(20261213)
PENTAGON = np.array([0.0, 3.0, 3.6 + 2.0j, 1.5 + 3.2j, -0.8 + 1.6j])  # convex, irregular
POLYGONS = {
    "triangle": regular_polygon(3),
    "square": regular_polygon(4),
    "hexagon": regular_polygon(6),
    "pentagon": PENTAGON,
}


def interior_points(polygon: np.ndarray, count: int, margin: float = 0.02) -> np.ndarray:
    """Random points strictly inside a convex polygon (as convex combinations)."""
    w = RNG.dirichlet(np.ones(polygon.size), size=count)
    centre = polygon.mean()
    z = w @ polygon
    return centre + (z - centre) * (1 - margin)


def edge_points(polygon: np.ndarray, per_edge: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = RNG.uniform(0, 1, per_edge * polygon.size)
    edge = np.repeat(np.arange(polygon.size), per_edge)
    start, stop = polygon[edge], polygon[(edge + 1) % polygon.size]
    return start + t * (stop - start), edge, t


CASES = [
    (family, name)
    for family in FAMILIES
    for name in POLYGONS
    if not (family == "harmonic" and name == "pentagon")
]
CASES.append(("harmonic", "pentagon"))


@pytest.mark.parametrize(("family", "name"), CASES)
def test_partition_of_unity_linear_precision(family, name):
    polygon = POLYGONS[name]
    z = interior_points(polygon, 300)
    values = barycentric_coordinates(polygon, z, family)
    assert values.shape == (z.size, polygon.size)
    np.testing.assert_allclose(values.sum(axis=1), 1.0, atol=1e-12)
    scale = np.abs(polygon).max()
    # Harmonic coordinates are piecewise linear FE fields: linear precision is exact only
    # up to the finite element solution's reproduction of linear data, which is exact.
    np.testing.assert_allclose(values @ polygon, z, atol=1e-11 * scale)


@pytest.mark.parametrize(("family", "name"), CASES)
def test_lagrange_and_linear_along_edges(family, name):
    polygon = POLYGONS[name]
    np.testing.assert_allclose(
        barycentric_coordinates(polygon, polygon, family), np.eye(polygon.size), atol=1e-12
    )
    z, edge, t = edge_points(polygon, 7)
    values = barycentric_coordinates(polygon, z, family)
    expected = np.zeros_like(values)
    rows = np.arange(z.size)
    expected[rows, edge] = 1 - t
    expected[rows, (edge + 1) % polygon.size] = t
    np.testing.assert_allclose(values, expected, atol=1e-12)


@pytest.mark.parametrize(("family", "name"), CASES)
def test_derivatives_match_finite_differences(family, name):
    polygon = POLYGONS[name]
    z = interior_points(polygon, 60, margin=0.1)
    _, dzbar = barycentric_coordinates(polygon, z, family, derivatives=True)
    # Derivatives of any barycentric map: sum_j dB_j = 0, sum z_j dB_j/dzbar = dz/dzbar = 0,
    # sum conj(z_j) dB_j/dzbar = d(zbar)/dzbar = 1.
    np.testing.assert_allclose(dzbar.sum(axis=1), 0, atol=1e-8)
    np.testing.assert_allclose(dzbar @ polygon, 0, atol=1e-8)
    np.testing.assert_allclose(dzbar @ polygon.conj(), 1, atol=1e-8)
    if family == "harmonic":
        return  # piecewise linear: one-sided differences would cross element edges
    h = 1e-5 * np.abs(polygon).max()
    dx = (barycentric_coordinates(polygon, z + h, family)
          - barycentric_coordinates(polygon, z - h, family)) / (2 * h)
    dy = (barycentric_coordinates(polygon, z + 1j * h, family)
          - barycentric_coordinates(polygon, z - 1j * h, family)) / (2 * h)
    np.testing.assert_allclose(dzbar, (dx + 1j * dy) / 2, atol=1e-7)


@pytest.mark.parametrize("family", FAMILIES)
def test_triangle_coordinates_are_unique(family):
    triangle = np.array([0.2 + 0.1j, 2.0 + 0.4j, 0.9 + 1.7j])
    z = interior_points(triangle, 50)
    reference = barycentric_coordinates(triangle, z, "triangulated")
    np.testing.assert_allclose(barycentric_coordinates(triangle, z, family), reference,
                               atol=1e-10)


def test_wachspress_equals_laplace_on_cyclic_polygons_and_bilinear_on_square():
    for n in (4, 6):
        polygon = regular_polygon(n)
        z = interior_points(polygon, 200)
        np.testing.assert_allclose(barycentric_coordinates(polygon, z, "wachspress"),
                                   barycentric_coordinates(polygon, z, "laplace"), atol=1e-12)
    square = regular_polygon(4)
    z = interior_points(square, 200)
    k = np.arange(4)
    bilinear = np.real((1 + z[:, None] * np.exp(-2j * np.pi * k / 4)) ** 2) / 4  # eq. 14
    np.testing.assert_allclose(barycentric_coordinates(square, z, "wachspress"), bilinear,
                               atol=1e-12)
    # ... and on the square the harmonic coordinates are the bilinear ones too.
    np.testing.assert_allclose(barycentric_coordinates(square, z, "harmonic"), bilinear,
                               atol=2e-4)


@pytest.mark.parametrize("family", sorted(THREE_POINT_EXPONENT))
@pytest.mark.parametrize("name", list(POLYGONS))
def test_gamma_form_reproduces_three_point_coordinates(family, name):
    polygon = POLYGONS[name]
    z = interior_points(polygon, 100)
    p = THREE_POINT_EXPONENT[family]
    gamma = gamma_coordinates(polygon, z, p)
    r = polygon - z[:, None]
    edges = np.roll(polygon, -1) - polygon
    # eq. 9: Bhat_j = gamma_j r_{j+1} / e_j - gamma_{j-1} r_{j-1} / e_{j-1}
    bhat = gamma * np.roll(r, -1, axis=1) / edges - np.roll(gamma * r, 1, axis=1) / np.roll(
        edges, 1)
    b = bhat / bhat.sum(axis=1, keepdims=True)
    np.testing.assert_allclose(np.imag(b), 0, atol=1e-12)
    expected = barycentric_coordinates(polygon, z, family)
    np.testing.assert_allclose(np.real(b), expected, atol=1e-11)
    # eq. 16: f(z) = sum gamma_j S_j(z) / sum gamma_j for any target polygon.
    target = polygon * (1.3 - 0.4j) + RNG.normal(size=polygon.size) * 0.1
    slopes = (np.roll(target, -1) - target) / edges
    similarities = target + slopes * (z[:, None] - polygon)
    mapped = (gamma * similarities).sum(axis=1) / gamma.sum(axis=1)
    np.testing.assert_allclose(mapped, expected @ target, atol=1e-11)


@pytest.mark.parametrize("family", [f for f in FAMILIES if f != "harmonic"])
def test_one_polygon_per_point_matches_single(family):
    polygons = np.stack([POLYGONS["hexagon"] * 2 + 1, POLYGONS["hexagon"] * (0.5 + 1j)] * 10)
    z = np.array([interior_points(p, 1)[0] for p in polygons])
    batch, dbatch = barycentric_coordinates(polygons, z, family, derivatives=True)
    for row in (0, 1):
        single, dsingle = barycentric_coordinates(polygons[row], z[row : row + 1], family,
                                                  derivatives=True)
        np.testing.assert_allclose(batch[row], single[0], atol=1e-12)
        np.testing.assert_allclose(dbatch[row], dsingle[0], atol=1e-8)


@pytest.mark.parametrize("family", FAMILIES)
def test_similarity_invariance(family):
    polygon = regular_polygon(6)
    z = interior_points(polygon, 40, margin=0.1)
    a, c = 3.0 * np.exp(0.7j), 5 - 2j
    values, dzbar = barycentric_coordinates(polygon, z, family, derivatives=True)
    moved, dmoved = barycentric_coordinates(a * polygon + c, a * z + c, family, derivatives=True)
    np.testing.assert_allclose(moved, values, atol=1e-10)
    np.testing.assert_allclose(dmoved, dzbar / np.conj(a), atol=1e-7)


def test_inputs_are_not_mutated():
    polygon = regular_polygon(6)
    z = interior_points(polygon, 10)
    before_polygon, before_z = polygon.copy(), z.copy()
    for family in FAMILIES:
        barycentric_coordinates(polygon, z, family, derivatives=True)
    np.testing.assert_array_equal(polygon, before_polygon)
    np.testing.assert_array_equal(z, before_z)


def test_signed_area_orientation():
    assert signed_area(regular_polygon(4)) == pytest.approx(2.0)
    assert signed_area(regular_polygon(4)[::-1]) == pytest.approx(-2.0)
    np.testing.assert_allclose(signed_area(np.stack([PENTAGON, PENTAGON[::-1]])),
                               [signed_area(PENTAGON), -signed_area(PENTAGON)])


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"coordinates": "bilinear"}, "coordinates must be one of"),
        ({"polygon": regular_polygon(6)[::-1]}, "counter-clockwise"),
        ({"polygon": np.array([0, 2, 1 + 0.1j, 2 + 2j, 2j])}, "convex"),
        ({"polygon": np.array([0, 1])}, "n >= 3"),
        ({"points": np.array([[0.1, 0.2]])}, "points must be one-dimensional"),
        ({"points": np.array([np.nan])}, "finite"),
        ({"points": np.array(["a"])}, "points must be"),
        ({"polygon": np.stack([regular_polygon(4)] * 3)}, "rows"),
        ({"polygon": np.stack([regular_polygon(4)] * 2), "coordinates": "harmonic"},
         "single"),
    ],
)
def test_validation(kwargs, message):
    args = {"polygon": regular_polygon(4), "points": np.array([0.1, 0.2j]),
            "coordinates": "mean_value"} | kwargs
    with pytest.raises(ValueError, match=message):
        barycentric_coordinates(args["polygon"], args["points"], args["coordinates"])


def test_gamma_validation():
    with pytest.raises(ValueError, match="p must be"):
        gamma_coordinates(regular_polygon(4), [0.1], 3)
    with pytest.raises(ValueError, match="n must be"):
        regular_polygon(2)


def test_edges_cross_of_simple_and_twisted_polygons():
    hexagon = np.exp(2j * np.pi * np.arange(6) / 6)
    notched = hexagon.copy()
    notched[0] = 0.2  # reflex but simple
    twisted = hexagon[[0, 1, 2, 4, 3, 5]]  # edges 2 -> 4 and 3 -> 5 cross
    np.testing.assert_array_equal(edges_cross(np.array([hexagon, notched, twisted])),
                                  [False, False, True])
    np.testing.assert_array_equal(
        edges_cross(np.array([[0, 1, 1j, 1 + 1j], [0, 1, 1 + 1j, 1j]])), [True, False])
    assert edges_cross(np.exp(2j * np.pi * np.arange(3) / 3)[None]).tolist() == [False]
    with pytest.raises(ValueError, match="polygons"):
        edges_cross(hexagon)


def test_a_convex_polygon_s_vertices_cross_in_every_order_but_its_own():
    # The vertices of a convex polygon in another cyclic order always make two edges cross
    # (a simple polygon on points in convex position is their convex hull, in order).
    import itertools

    convex = np.exp(2j * np.pi * (np.arange(5) + 0.1 * np.random.default_rng(3).random(5)) / 5)
    orders = np.array([(0, *rest) for rest in itertools.permutations(range(1, 5))])
    crossed = edges_cross(convex[orders])
    own = np.array([list(o) in ([0, 1, 2, 3, 4], [0, 4, 3, 2, 1]) for o in orders.tolist()])
    np.testing.assert_array_equal(crossed, ~own)
    # Star-shaped polygons (vertices in angular order about a point of their kernel: no
    # angular gap of pi or more) never cross.
    rng = np.random.default_rng(4)
    angles = 2 * np.pi * (np.arange(7) + rng.uniform(0, 0.9, (200, 7))) / 7
    stars = rng.uniform(0.2, 1.0, (200, 7)) * np.exp(1j * angles)
    assert not edges_cross(stars).any()
