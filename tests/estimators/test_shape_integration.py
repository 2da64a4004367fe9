"""integrate_shape against closed forms: arc, straight tube, pure twist, shape errors."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from estimators.shape_integration import ShapeIntegrator, integrate_shape

ARCS = np.linspace(1.0, 118.0, 40)
TIP = 120.0


def arc_point(kappa_per_m: float, phi: float, s_mm: float) -> np.ndarray:
    """Closed-form point at arc s (mm) of a planar arc bending toward (cos phi, sin phi)."""
    if kappa_per_m == 0.0:
        return np.array([0.0, 0.0, s_mm])
    radius = 1000.0 / kappa_per_m
    lateral = radius * (1.0 - math.cos(s_mm / radius))
    return np.array(
        [lateral * math.cos(phi), lateral * math.sin(phi), radius * math.sin(s_mm / radius)]
    )


@pytest.mark.parametrize("kappa", [5.0, 40.0, 133.0])
@pytest.mark.parametrize("phi", [0.0, 1.0, -2.5])
def test_constant_curvature_gives_the_arc(kappa: float, phi: float) -> None:
    shape = (1, ARCS.size)
    nodes, tip = integrate_shape(
        np.full(shape, kappa), np.full(shape, phi), np.zeros(shape), ARCS, TIP
    )
    expected = np.stack([arc_point(kappa, phi, s) for s in ARCS])
    np.testing.assert_allclose(nodes[0], expected, atol=1e-9)
    np.testing.assert_allclose(tip[0], arc_point(kappa, phi, TIP), atol=1e-9)


def test_zero_curvature_is_the_z_axis() -> None:
    zeros = np.zeros((2, ARCS.size))
    nodes, tip = integrate_shape(zeros, zeros, zeros, ARCS, TIP)
    np.testing.assert_allclose(nodes[..., :2], 0.0, atol=1e-12)
    np.testing.assert_allclose(nodes[..., 2], np.broadcast_to(ARCS, (2, ARCS.size)))
    np.testing.assert_allclose(tip, [[0.0, 0.0, TIP]] * 2)


def test_pure_twist_leaves_the_centreline_straight() -> None:
    zeros = np.zeros((1, ARCS.size))
    nodes, tip = integrate_shape(zeros, zeros, np.full_like(zeros, 50.0), ARCS, TIP)
    np.testing.assert_allclose(nodes[0, :, :2], 0.0, atol=1e-12)
    np.testing.assert_allclose(tip[0], [0.0, 0.0, TIP], atol=1e-12)


def test_wrong_shapes_raise() -> None:
    good = np.zeros((1, ARCS.size))
    shapes = (
        r"^curvature, bend direction and twist must share shape \(B, M\) with M = "
        r"len\(node_arc_mm\); got "
    )
    with pytest.raises(ValueError, match=shapes + r"\(1, 40\), \(1, 3\), \(1, 40\), \(40,\)$"):
        integrate_shape(good, np.zeros((1, 3)), good, ARCS, TIP)
    with pytest.raises(ValueError, match=shapes):
        integrate_shape(good, good, good, ARCS[:-1], TIP)


ORDER = r"^node_arc_mm must increase from >= 0 and end at or before tip_arc_mm$"


@pytest.mark.parametrize(
    ("arcs", "tip"),
    [
        (ARCS[::-1], TIP),  # decreasing
        (np.array([1.0, 2.0, 2.0, 3.0]), TIP),  # a repeated node
        (np.array([-1.0, 2.0, 3.0, 4.0]), TIP),  # before the base
        (np.array([1.0, 2.0, 3.0, 4.0]), 3.5),  # tip before the last node
        (ARCS, 100.0),
    ],
)
def test_bad_arcs_raise(arcs: np.ndarray, tip: float) -> None:
    zeros = np.zeros((1, arcs.size))
    with pytest.raises(ValueError, match=ORDER):
        integrate_shape(zeros, zeros, zeros, arcs, tip)


def test_a_node_at_the_base_and_one_at_the_tip_are_allowed() -> None:
    arcs = np.array([0.0, 40.0, 120.0])
    nodes, tip = integrate_shape(np.zeros((1, 3)), np.zeros((1, 3)), np.zeros((1, 3)), arcs, 120.0)
    np.testing.assert_allclose(nodes[0], [[0, 0, 0], [0, 0, 40], [0, 0, 120]], atol=1e-12)
    np.testing.assert_allclose(tip[0], [0, 0, 120], atol=1e-12)


# ---------------------------------------------------------------------------- non-commuting shapes
# Nodes at the centres of 40 cells of 3 mm: cell i is [3i, 3i + 3], so the proximal half of the
# tube is exactly nodes 0..19 and the distal half nodes 20..39.
CELL_MM = 3.0
CENTRES = CELL_MM * (np.arange(40) + 0.5)


def rot_y(angle: float) -> np.ndarray:
    """Rotation about y: turns +z toward +x."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def piece(length: float, s: float, kappa: float, phi: float, twist: float):
    """Displacement and rotation after arc ``s`` into a piece that is either a planar arc of
    curvature ``kappa`` (1/m) toward material angle ``phi`` or a pure twist ``twist`` (rad/m)."""
    assert 0.0 <= s <= length and (kappa == 0.0 or twist == 0.0)
    if kappa == 0.0:
        return np.array([0.0, 0.0, s]), rot_z(twist * s / 1000.0)
    radius = 1000.0 / kappa
    angle = s / radius
    lateral = radius * (1.0 - math.cos(angle))
    offset = np.array([lateral * math.cos(phi), lateral * math.sin(phi), radius * math.sin(angle)])
    # the arc toward phi is the arc toward +x seen in a frame turned by phi about z
    return offset, rot_z(phi) @ rot_y(angle) @ rot_z(-phi)


def closed_form_point(pieces: list[tuple[float, float, float, float]], s_mm: float) -> np.ndarray:
    """Point at arc ``s_mm`` of a tube of ``pieces`` (length, kappa, phi, twist), base frame."""
    position, frame, start = np.zeros(3), np.eye(3), 0.0
    for length, kappa, phi, twist in pieces:
        into = min(max(s_mm - start, 0.0), length)
        offset, rotation = piece(length, into, kappa, phi, twist)
        if s_mm <= start + length:
            return position + frame @ offset
        position, frame, start = position + frame @ offset, frame @ rotation, start + length
    raise AssertionError("s_mm beyond the tube")


def integrate_pieces(pieces):
    """integrate_shape on the node values of ``pieces`` (each a whole number of cells)."""
    values = []
    for length, kappa, phi, twist in pieces:
        cells = round(length / CELL_MM)
        assert cells * CELL_MM == length
        values += [(kappa, phi, twist)] * cells
    kappa, phi, twist = (np.array(v)[None, :] for v in zip(*values, strict=True))
    return integrate_shape(kappa, phi, twist, CENTRES, 120.0)


NON_COMMUTING = {
    # proximal half toward +x, distal half toward material +y (two bending planes)
    "two_plane": [(60.0, 60.0, 0.0, 0.0), (60.0, 80.0, math.pi / 2, 0.0)],
    # the same plane, opposite directions
    "s_bend": [(60.0, 50.0, 0.0, 0.0), (60.0, 50.0, math.pi, 0.0)],
    # a quarter turn of twist, then a bend toward material +x, which now points along world +y
    "twist_then_bend": [(60.0, 0.0, 0.0, 1000.0 * (math.pi / 2) / 60.0), (60.0, 70.0, 0.0, 0.0)],
    # bend, twist back by a third of a turn, bend again
    "bend_twist_bend": [
        (36.0, 90.0, 0.3, 0.0),
        (24.0, 0.0, 0.0, -1000.0 * (2 * math.pi / 3) / 24.0),
        (60.0, 40.0, 0.3, 0.0),
    ],
}


@pytest.mark.parametrize("name", NON_COMMUTING)
def test_non_commuting_shapes_match_the_closed_form(name: str) -> None:
    pieces = NON_COMMUTING[name]
    nodes, tip = integrate_pieces(pieces)
    expected = np.stack([closed_form_point(pieces, s) for s in CENTRES])
    np.testing.assert_allclose(nodes[0], expected, atol=1e-9)
    np.testing.assert_allclose(tip[0], closed_form_point(pieces, 120.0), atol=1e-9)


def test_twist_turns_a_later_bend_with_the_right_hand() -> None:
    """Written out: after +90 deg of twist the material x axis points along world +y, so the
    distal arc of radius r = 1000/70 mm bends toward +y."""
    _, tip = integrate_pieces(NON_COMMUTING["twist_then_bend"])
    r = 1000.0 / 70.0
    np.testing.assert_allclose(
        tip[0], [0.0, r * (1 - math.cos(60 / r)), 60.0 + r * math.sin(60 / r)], atol=1e-9
    )


# ---------------------------------------------------------------------------- numerical oracle
def hat(u: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -u[2], u[1]], [u[2], 0.0, -u[0]], [-u[1], u[0], 0.0]])


def quadrature_shape(rates: np.ndarray, edges: np.ndarray, where: np.ndarray) -> np.ndarray:
    """Points at arcs ``where`` of a tube whose frame turns at constant rate ``rates[i]``
    (rad/mm, material frame) on ``[edges[i], edges[i+1]]``: R' = R hat(u), p' = R e_z, with the
    rotations from scipy's matrix exponential and p by 8-point Gauss-Legendre on each piece."""
    from scipy.linalg import expm

    gl_x, gl_w = np.polynomial.legendre.leggauss(8)
    cuts = np.unique(np.concatenate([edges, where]))
    position, frame, out = np.zeros(3), np.eye(3), {0.0: np.zeros(3)}
    for a, b in itertools.pairwise(cuts):
        u = hat(rates[np.searchsorted(edges, 0.5 * (a + b)) - 1])
        half = 0.5 * (b - a)
        for x, w in zip(gl_x, gl_w, strict=True):
            position = position + half * w * (frame @ expm(u * half * (x + 1.0)))[:, 2]
        frame = frame @ expm(u * (b - a))
        out[float(b)] = position.copy()
    return np.stack([out[float(s)] for s in where])


def node_cells(arcs: np.ndarray, tip: float) -> np.ndarray:
    """Cell edges of the nodes: the base, the midpoints between nodes, the tip."""
    return np.concatenate([[0.0], 0.5 * (arcs[1:] + arcs[:-1]), [tip]])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_uneven_nodes_and_varying_bend_and_twist_match_a_quadrature(seed: int) -> None:
    rng = np.random.default_rng(seed)
    arcs = np.sort(rng.uniform(2.0, 115.0, 25))
    s = arcs / 120.0
    kappa = 60.0 + 50.0 * np.sin(2 * math.pi * s + seed)  # 10..110 1/m
    phi = 4.0 * s - 2.0 + rng.uniform(-0.3, 0.3, s.size)
    twist = 80.0 * np.cos(3 * s + seed)  # +-80 rad/m
    nodes, tip = integrate_shape(kappa[None], phi[None], twist[None], arcs, 120.0)
    rates = np.column_stack([-kappa * np.sin(phi), kappa * np.cos(phi), twist]) / 1000.0
    edges = node_cells(arcs, 120.0)
    expected = quadrature_shape(rates, edges, np.append(arcs, 120.0))
    np.testing.assert_allclose(nodes[0], expected[:-1], atol=1e-7)
    np.testing.assert_allclose(tip[0], expected[-1], atol=1e-7)
    assert np.linalg.norm(tip[0] - [0.0, 0.0, 120.0]) > 20.0  # a strongly bent tube


def test_batch_rows_are_integrated_independently() -> None:
    rng = np.random.default_rng(3)
    kappa, phi, twist = (
        rng.uniform(0, 100, (3, 40)),
        rng.uniform(-3, 3, (3, 40)),
        rng.uniform(-50, 50, (3, 40)),
    )
    nodes, tip = integrate_shape(kappa, phi, twist, CENTRES, 120.0)
    for row in range(3):
        one_nodes, one_tip = integrate_shape(kappa[row], phi[row], twist[row], CENTRES, 120.0)
        np.testing.assert_allclose(nodes[row], one_nodes[0], atol=1e-12)
        np.testing.assert_allclose(tip[row], one_tip[0], atol=1e-12)


# ------------------------------------------------------------------------ the chain's kinematics
def chain_cases() -> dict[str, np.ndarray]:
    from fbg_env.sim.chain_kinematics import ChainKinematics
    from fbg_env.sim.scope_config import ScopeConfig

    n = ChainKinematics(ScopeConfig()).num_joints  # 10 shaft joints, then 10 bending joints
    two_plane, s_bend, mixed = np.zeros(2 * n), np.zeros(2 * n), np.zeros(2 * n)
    two_plane[1:20:2] = 0.02  # the shaft bends gently toward +x (y joints)
    two_plane[21:30:2] = 0.3  # the proximal bending section toward +x ...
    two_plane[30:40:2] = 0.3  # ... its distal half about x (toward -y)
    s_bend[21:30:2], s_bend[31:40:2] = 0.25, -0.25
    mixed[0::2], mixed[1::2] = 0.12, 0.2  # both joints at once: the profile has twist
    cases = {"two_plane": two_plane, "s_bend": s_bend, "x_and_y": mixed}
    rng = np.random.default_rng(11)
    for i in range(3):
        cases[f"random_{i}"] = rng.uniform(-0.2, 0.2, 2 * n)
    return cases


CHAIN_CASES = chain_cases()


def chain_profile_at_cell_centres(q: np.ndarray):
    """The chain's piecewise-constant profile at the centres of 1 mm cells (every joint piece
    is a whole number of cells), the chain and its joint frames."""
    from fbg_env.sim.chain_kinematics import ChainKinematics
    from fbg_env.sim.scope_config import ScopeConfig

    chain = ChainKinematics(ScopeConfig())
    centres = np.arange(120) + 0.5
    c, twist, _ = chain.profile(q).sample(centres)
    return chain, centres, np.hypot(c[:, 0], c[:, 1]), np.arctan2(c[:, 1], c[:, 0]), twist


@pytest.mark.parametrize("name", CHAIN_CASES)
def test_the_chain_profile_integrates_to_the_chains_own_joint_polygon(name: str) -> None:
    """Each joint's rotation stands for its piece's curvature (midpoint rule), so the curve of the
    chain's profile meets every joint of the polygon to O(l^3 kappa^2) per piece: well under
    0.5 mm here, against the tens of mm a wrong composition, twist sign or cell gives."""
    q = CHAIN_CASES[name]
    chain, centres, kappa, phi, twist = chain_profile_at_cell_centres(q)
    positions, rotations = chain.joint_frames(q)
    # the point at arc s is the tip of the tube cut at s (the last cell ends there)
    joints = np.stack(
        [
            integrate_shape(kappa[:k], phi[:k], twist[:k], centres[:k], float(k))[1][0]
            for k in np.round(chain.joint_arc_mm).astype(int)
        ]
    )
    np.testing.assert_allclose(joints, positions, atol=0.5)
    _, tip = integrate_shape(kappa, phi, twist, centres, 120.0)
    chain_tip, _ = chain.points_at(np.array([120.0]), positions, rotations)
    np.testing.assert_allclose(tip[0], chain_tip[0], atol=0.5)


@pytest.mark.parametrize("name", CHAIN_CASES)
def test_ground_truth_cell_means_reintegrate_to_the_chain_nodes(name: str) -> None:
    """The simulator's convention, rebuilt kinematically: node curvature and twist are the means
    of the chain's profile over each node's cell (base / midpoints / tip) and node positions are
    the chain's centreline there; integrating the means gives back the nodes."""
    from fbg_env.sensing.fiber_layout import FiberLayout

    q = CHAIN_CASES[name]
    chain, *_ = chain_profile_at_cell_centres(q)
    arcs = np.asarray(FiberLayout().axial_positions_mm)
    edges = node_cells(arcs, 120.0)
    c, twist, _ = chain.profile(q).average(edges[:-1], edges[1:])
    nodes, tip = integrate_shape(
        np.hypot(c[:, 0], c[:, 1]), np.arctan2(c[:, 1], c[:, 0]), twist, arcs, 120.0
    )
    positions, rotations = chain.joint_frames(q)
    truth_nodes, _ = chain.points_at(arcs, positions, rotations)
    truth_tip, _ = chain.points_at(np.array([120.0]), positions, rotations)
    np.testing.assert_allclose(nodes[0], truth_nodes, atol=1.0)
    np.testing.assert_allclose(tip[0], truth_tip[0], atol=1.0)


def test_float32_inputs_are_integrated_in_double_precision() -> None:
    """Learned estimators hand over float32 arrays (torch); the integration runs in float64, so
    the result is the float64 one of the same values, not a float32 approximation."""
    rng = np.random.default_rng(4)
    kappa = rng.uniform(0, 120, (2, 40)).astype(np.float32)
    phi = rng.uniform(-3, 3, (2, 40)).astype(np.float32)
    twist = rng.uniform(-60, 60, (2, 40)).astype(np.float32)
    arcs = (CENTRES + rng.uniform(-0.3, 0.3, 40)).astype(np.float32)
    nodes, tip = integrate_shape(kappa, phi, twist, arcs, 120.0)
    wide = [a.astype(np.float64) for a in (kappa, phi, twist, arcs)]
    nodes64, tip64 = integrate_shape(*wide, 120.0)
    assert nodes.dtype == tip.dtype == np.float64
    np.testing.assert_allclose(nodes, nodes64, rtol=0, atol=1e-10)
    np.testing.assert_allclose(tip, tip64, rtol=0, atol=1e-10)


def test_integrator_takes_float32_inputs_as_their_float64_values() -> None:
    rng = np.random.default_rng(3)
    arcs = np.linspace(3.0, 117.0, 40)
    integrate = ShapeIntegrator(arcs, 120.0)
    kappa = rng.uniform(0.0, 60.0, (2, 40)).astype(np.float32)
    phi = rng.uniform(-math.pi, math.pi, (2, 40)).astype(np.float32)
    tau = rng.normal(0.0, 2.0, (2, 40)).astype(np.float32)
    nodes32, tip32 = integrate(kappa, phi, tau)
    nodes64, tip64 = integrate(*(a.astype(np.float64) for a in (kappa, phi, tau)))
    assert nodes32.dtype == np.float64
    np.testing.assert_array_equal(nodes32, nodes64)
    np.testing.assert_array_equal(tip32, tip64)


def test_integrator_node_layouts_at_their_limits() -> None:
    one = ShapeIntegrator(np.array([60.0]), 120.0)  # a single node is a layout
    nodes, tip = one(np.zeros(1), np.zeros(1), np.zeros(1))
    np.testing.assert_allclose(tip, [[0.0, 0.0, 120.0]])
    np.testing.assert_allclose(nodes, [[[0.0, 0.0, 60.0]]])
    for arcs in (np.zeros(0), np.ones((2, 2))):
        with pytest.raises(ValueError, match=r"node_arc_mm must have shape \(M,\), got"):
            ShapeIntegrator(arcs, 120.0)


def test_inputs_of_any_real_dtype_integrate_as_float64() -> None:
    """Curvature, direction and twist are cast to float64 first: float16 (which the compiled
    kernel does not take), float32 and integer node values give the bits their float64 values
    give."""
    rng = np.random.default_rng(5)
    arcs = np.linspace(5.0, 115.0, 12)
    kappa = rng.uniform(0.0, 60.0, (3, 12)).astype(np.float16)
    phi = rng.uniform(-3.0, 3.0, (3, 12)).astype(np.float32)
    tau = rng.uniform(-20.0, 20.0, (3, 12)).astype(np.float16)
    nodes, tip = integrate_shape(kappa, phi, tau, arcs, 120.0)
    as_ints = integrate_shape(np.rint(kappa).astype(np.int64), phi, tau, arcs, 120.0)
    as_floats = integrate_shape(np.rint(kappa).astype(np.float64), phi, tau, arcs, 120.0)
    assert as_ints[0].tobytes() == as_floats[0].tobytes()
    ref_nodes, ref_tip = integrate_shape(
        kappa.astype(np.float64), phi.astype(np.float64), tau.astype(np.float64), arcs, 120.0
    )
    assert nodes.dtype == tip.dtype == np.float64
    assert nodes.tobytes() == ref_nodes.tobytes() and tip.tobytes() == ref_tip.tobytes()
