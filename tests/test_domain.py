import meshio
import numpy as np
import pytest
import skfem

import femsand as fs
from femsand.errors import BoundaryError, MeshError
from femsand.io.bundled import bundled_mesh


@pytest.mark.parametrize(
    "name, open_len, wall_len",
    [
        ("disk", 2 * np.pi, 0.0),
        ("table", 8.0, 0.0),
        ("bin", 2.0, 4.0),
        ("lshape", 6.0, 2.0),
        ("plate_hole", 2 * np.pi * 0.25, 8.0),
    ],
)
def test_bundled_meshes_load_with_their_parts(meshes, name, open_len, wall_len):
    dom = fs.Domain.from_file(meshes / f"{name}.msh")
    L = lambda f: dom.facet_lengths(f).sum()
    assert L(dom.open_facets) == pytest.approx(open_len, rel=2e-3)
    assert L(dom.wall_facets) == pytest.approx(wall_len, rel=2e-3, abs=1e-12)
    assert dom.open_facets.size + dom.wall_facets.size == dom.mesh.boundary_facets().size


def test_msh22_and_msh41_give_the_same_domain(meshes):
    a = fs.Domain.from_file(meshes / "bin.msh")
    b = fs.Domain.from_file(meshes / "bin_v22.msh")
    assert a.nnodes == b.nnodes and a.ntriangles == b.ntriangles
    np.testing.assert_allclose(
        np.sort(a.facet_midpoints(a.open_facets)[0]), np.sort(b.facet_midpoints(b.open_facets)[0])
    )


def test_predicate_open_rest_is_wall():
    m = skfem.MeshTri.init_sqsymmetric().refined(3)
    dom = fs.Domain(m, open=lambda x, y: y < 1e-9)
    assert dom.facet_lengths(dom.open_facets).sum() == pytest.approx(1.0)
    assert dom.facet_lengths(dom.wall_facets).sum() == pytest.approx(3.0)
    # the corner nodes shared by open and wall facets are Dirichlet (open wins)
    assert set(np.nonzero(dom.boundary_tags() == 1)[0]) == set(dom.open_nodes)
    assert np.all(m.p[1, dom.open_nodes] < 1e-12)


def test_facet_indices_and_group_names():
    dom = fs.Domain.rectangle((0, 0), (2, 1), h=0.2, open="top")
    assert dom.facet_lengths(dom.open_facets).sum() == pytest.approx(2.0)
    again = fs.Domain(dom.mesh, open=dom.open_facets, wall=["left", "right", "bottom"])
    np.testing.assert_array_equal(again.wall_facets, dom.wall_facets)


def test_refinement_keeps_boundary_parts():
    dom = fs.Domain.from_file(bundled_mesh("lshape"))
    fine = dom.refined()
    assert fine.ntriangles == 4 * dom.ntriangles
    for a, b in ((dom.open_facets, fine.open_facets), (dom.wall_facets, fine.wall_facets)):
        assert fine.facet_lengths(b).sum() == pytest.approx(dom.facet_lengths(a).sum())
        assert b.size == 2 * a.size
    assert fine.mesh_size == pytest.approx(dom.mesh_size / 2, rel=0.02)


def test_builtin_disk_has_requested_size():
    dom = fs.Domain.disk(radius=2.0, h=0.2)
    assert dom.area == pytest.approx(4 * np.pi, rel=1e-2)
    assert 0.15 < dom.mesh_size < 0.22
    assert dom.wall_facets.size == 0
    assert dom.smallest_angle() > 25


def test_unknown_group_is_named(meshes):
    with pytest.raises(BoundaryError, match=r"unknown boundary group\(s\) \['outlet'\]"):
        fs.Domain.from_file(meshes / "bin.msh", open="outlet")


def test_missing_part_and_overlap_are_errors():
    m = skfem.MeshTri.init_sqsymmetric().refined(2)
    with pytest.raises(BoundaryError, match="neither the open nor the wall"):
        fs.Domain(m, open=lambda x, y: y < 1e-9, wall=lambda x, y: x < 1e-9)
    with pytest.raises(BoundaryError, match="in both the open and the wall"):
        fs.Domain(m, open="all", wall=lambda x, y: x < 1e-9)
    with pytest.raises(BoundaryError, match="not boundary facets"):
        fs.Domain(m, open=np.array([0, 1, 2, 3, 4, 5, 6, 7, 8]))


def test_non_triangle_mesh_file_is_refused(tmp_path):
    pts = np.array([[0, 0], [1, 0], [1, 1], [0, 1.0]])
    path = tmp_path / "quad.vtu"
    meshio.write(path, meshio.Mesh(pts, [("quad", np.array([[0, 1, 2, 3]]))]))
    with pytest.raises(MeshError, match="no linear triangles"):
        fs.Domain.from_file(path)
    with pytest.raises(MeshError, match="not found"):
        fs.Domain.from_file(tmp_path / "missing.msh")
    bad = tmp_path / "garbage.msh"
    bad.write_text("this is not a mesh\n")
    with pytest.raises(MeshError, match="cannot read mesh file"):
        fs.Domain.from_file(bad)


def test_quad_skfem_mesh_and_degenerate_triangles_are_refused():
    with pytest.raises(MeshError, match="triangle"):
        fs.Domain(skfem.MeshQuad())
    p = np.array([[0, 1, 2, 0.0], [0, 0, 0, 1.0]])
    t = np.array([[0, 1, 2], [0, 1, 3]]).T
    with pytest.raises(MeshError, match="degenerate"):
        fs.Domain(skfem.MeshTri(p, t))


def test_summary_lists_parts(meshes):
    text = fs.Domain.from_file(meshes / "plate_hole.msh").summary()
    assert "smallest angle" in text and "wall (Gamma2)" in text and "triangles: " in text
    # the mesh's own groups are listed once, under their own heading, after the parts
    parts, groups = text.split("boundary parts:\n")[1].split("boundary groups of the mesh:\n")
    assert [line.split()[0] for line in parts.splitlines()] == ["open", "wall"]
    assert sorted(line.split()[0] for line in groups.splitlines()) == ["open", "wall"]


# ---------------------------------------------------------------- boundary parts, exact
# on the unit square cut into 32 triangles: 4 facets of length 1/4 on each side

SIDES = {
    "left": lambda x: x[0] < 1e-9,
    "right": lambda x: x[0] > 1 - 1e-9,
    "bottom": lambda x: x[1] < 1e-9,
    "top": lambda x: x[1] > 1 - 1e-9,
}


def square(*names):
    """The unit square with the named boundary groups: the four sides by default,
    ``"open"`` for the top and ``"wall"`` for the three other sides."""
    m = skfem.MeshTri().refined(2)
    if not names:
        return m.with_defaults()
    preds = {"open": SIDES["top"], "wall": lambda x: ~SIDES["top"](x), **SIDES}
    return m.with_boundaries({n: preds[n] for n in names})


def lengths(dom):
    return (
        float(dom.facet_lengths(dom.open_facets).sum()),
        float(dom.facet_lengths(dom.wall_facets).sum()),
    )


def sides_of(dom, facets):
    """Which sides the facets lie on, as a sorted list of (side, count)."""
    x = dom.facet_midpoints(facets)
    names = [n for f in x.T for n, p in SIDES.items() if p(f[:, None])[0]]
    return sorted((n, names.count(n)) for n in set(names))


def test_default_parts_follow_the_open_and_wall_groups():
    both = fs.Domain(square("open", "wall"))
    assert sides_of(both, both.open_facets) == [("top", 4)] and lengths(both) == (1.0, 3.0)
    # only an "open" group: the rest is wall
    only_open = fs.Domain(square("open"))
    assert sides_of(only_open, only_open.open_facets) == [("top", 4)]
    assert lengths(only_open) == (1.0, 3.0)
    # only a "wall" group: the rest is open
    only_wall = fs.Domain(square("wall"))
    assert sides_of(only_wall, only_wall.open_facets) == [("top", 4)]
    assert lengths(only_wall) == (1.0, 3.0)
    # other groups, or none: all open
    for m in (square(), square("left"), skfem.MeshTri().refined(2)):
        dom = fs.Domain(m)
        assert lengths(dom) == (4.0, 0.0) and dom.wall_facets.size == 0
    # a spec given explicitly overrides the groups
    flipped = fs.Domain(square("open", "wall"), open="wall")
    assert lengths(flipped) == (3.0, 1.0)


def test_one_spec_given_makes_the_other_the_rest():
    m = square()
    walls = fs.Domain(m, wall="left")
    assert sides_of(walls, walls.wall_facets) == [("left", 4)]
    assert lengths(walls) == (3.0, 1.0)
    again = fs.Domain(m, open="rest", wall="left")
    np.testing.assert_array_equal(again.open_facets, walls.open_facets)
    opened = fs.Domain(m, open=["left", "top"])
    assert sides_of(opened, opened.open_facets) == [("left", 4), ("top", 4)]
    assert sides_of(opened, opened.wall_facets) == [("bottom", 4), ("right", 4)]
    assert fs.Domain(m, open=["left", "top"], wall="rest").wall_facets.tolist() == (
        opened.wall_facets.tolist()
    )
    # "all" as either part
    assert lengths(fs.Domain(m, open="all")) == (4.0, 0.0)
    closed = fs.Domain(m, open=[], wall="all")
    assert lengths(closed) == (0.0, 4.0) and closed.open_facets.size == 0
    assert lengths(fs.Domain(m, wall="all")) == (0.0, 4.0)
    # both given explicitly and complementary
    split = fs.Domain(m, open="bottom", wall=("left", "right", "top"))
    assert sides_of(split, split.open_facets) == [("bottom", 4)]
    assert split.open_facets.dtype == np.int64 and split.wall_facets.dtype == np.int64
    assert split.parent is None


def test_groups_as_any_iterable_of_names():
    m = square()
    dom = fs.Domain(m, open=(n for n in ["left", "right"]))
    assert sides_of(dom, dom.open_facets) == [("left", 4), ("right", 4)]
    dom = fs.Domain(m, open=np.array(["bottom"]), wall=iter(["left", "right", "top"]))
    assert sides_of(dom, dom.open_facets) == [("bottom", 4)]


def test_predicate_splits_a_side():
    m = square()
    dom = fs.Domain(m, open=lambda x, y: (y < 1e-9) & (x < 0.5))
    assert dom.open_facets.size == 2 and lengths(dom) == (0.5, 3.5)
    np.testing.assert_allclose(np.sort(dom.facet_midpoints(dom.open_facets)[0]), [0.125, 0.375])
    dom = fs.Domain(m, open=lambda x, y: y < 1e-9, wall=lambda x, y: y > 1e-9)
    assert lengths(dom) == (1.0, 3.0)


def test_facet_index_specs():
    m = square()
    bf = m.boundary_facets()
    nf = m.facets.shape[1]
    assert bf[0] == 0  # facet 0 is on the boundary
    one = fs.Domain(m, open=np.array([0]))
    assert one.open_facets.tolist() == [0] and one.wall_facets.size == 15
    top = fs.Domain(m, open="top").open_facets
    dom = fs.Domain(m, open=np.array(top[::-1].tolist() * 2))  # any order, repeats
    np.testing.assert_array_equal(dom.open_facets, top)
    dom = fs.Domain(m, open=np.array([], dtype=int), wall="all")
    assert dom.open_facets.size == 0 and lengths(dom) == (0.0, 4.0)
    interior = np.setdiff1d(np.arange(nf), bf)[:1]
    for bad in (interior, np.array([nf]), np.array([bf[-1] - nf])):
        for kw in (dict(open=bad), dict(wall=bad), dict(open="top", wall=bad)):
            with pytest.raises(BoundaryError, match="= lists facet indices that are not boundary"):
                fs.Domain(m, **kw)


def test_boundary_error_messages():
    m = square()

    def message(**kw):
        with pytest.raises(BoundaryError) as info:
            fs.Domain(**kw)
        return str(info.value)

    known = "the mesh has ['bottom', 'left', 'right', 'top']"
    assert message(mesh=m, open="spout") == (
        f"unknown boundary group(s) ['spout'] for the open part; {known}"
    )
    assert message(mesh=m, wall="pipe") == (
        f"unknown boundary group(s) ['pipe'] for the wall part; {known}"
    )
    assert message(mesh=m, open="spout", wall="left") == (
        f"unknown boundary group(s) ['spout'] for the open part; {known}"
    )
    assert message(mesh=m, open="top", wall=["left", "pipe", "x"]) == (
        f"unknown boundary group(s) ['pipe', 'x'] for the wall part; {known}"
    )
    # the groups femsand keeps for refinement are not listed
    fine = fs.Domain(m, open="top").refined()
    assert message(mesh=fine.mesh, open="spout").endswith(known)
    assert message(mesh=skfem.MeshTri().refined(1), open="top") == (
        "unknown boundary group(s) ['top'] for the open part; the mesh has no named "
        "boundary groups (gmsh physical groups must be named to be read)"
    )
    assert message(mesh=m, open="rest", wall="rest") == "open and wall cannot both be 'rest'"
    assert message(mesh=m, open=lambda x, y: True) == (
        "the open predicate must return one boolean per facet midpoint (shape (16,)), got shape ()"
    )
    assert message(mesh=m, open="top", wall=lambda x, y: x[:3] > 0) == (
        "the wall predicate must return one boolean per facet midpoint (shape (16,)), "
        "got shape (3,)"
    )
    assert message(mesh=m, open=np.array([0.5])) == (
        "open= must be 'all', 'rest', group name(s), a predicate f(x, y) or an integer "
        "array of facet indices; got an array of dtype float64"
    )
    assert message(mesh=m, open="bottom", wall="left") == (
        "8 boundary facet(s) are in neither the open nor the wall part (first at x=1, "
        "y=0.125); give open= or wall= as 'rest' to assign the remaining boundary"
    )
    assert message(mesh=m, open=["bottom", "left"], wall=["left", "right", "top"]) == (
        "4 boundary facet(s) are in both the open and the wall part (first at x=0, y=0.125)"
    )


def test_only_linear_triangle_meshes():
    for mesh, name in ((skfem.MeshTri2(), "MeshTri2"), (skfem.MeshQuad(), "MeshQuad1")):
        with pytest.raises(MeshError) as info:
            fs.Domain(mesh)
        assert str(info.value) == (
            f"Domain needs a linear triangle mesh (skfem.MeshTri), got {name}"
        )


def test_open_nodes_and_boundary_tags():
    m = square()
    dom = fs.Domain(m, open="top")
    x, y = m.p
    np.testing.assert_array_equal(dom.open_nodes, np.sort(np.nonzero(y > 1 - 1e-9)[0]))
    tags = dom.boundary_tags()
    # 9 interior nodes, the 5 on the open top (its corners included), 11 on walls only
    assert np.bincount(tags).tolist() == [9, 5, 11]
    np.testing.assert_array_equal(np.nonzero(tags == 1)[0], dom.open_nodes)
    on_boundary = (x < 1e-9) | (x > 1 - 1e-9) | (y < 1e-9) | (y > 1 - 1e-9)
    np.testing.assert_array_equal(tags == 0, ~on_boundary)
    # walls are not open: an all-wall box has no open node, every boundary node is 2
    box = fs.Domain(m, open=[], wall="all")
    assert box.open_nodes.size == 0
    np.testing.assert_array_equal(box.boundary_tags(), np.where(on_boundary, 2, 0))
    assert np.bincount(fs.Domain(m).boundary_tags()).tolist() == [9, 16]


def test_parts_names_facets_and_lengths():
    dom = fs.Domain(square(), open=lambda x, y: y < 1e-9)
    parts = dom.parts()
    assert [(p.name, p.facets.size, p.length) for p in parts] == [
        ("open (Gamma1)", 4, 1.0),
        ("wall (Gamma2)", 12, 3.0),
        ("bottom", 4, 1.0),
        ("left", 4, 1.0),
        ("right", 4, 1.0),
        ("top", 4, 1.0),
    ]
    np.testing.assert_array_equal(parts[0].facets, dom.open_facets)
    np.testing.assert_array_equal(parts[1].facets, dom.wall_facets)
    # refinement keeps the parts and the groups, and adds no group of its own
    fine = dom.refined()
    assert [(p.name, p.facets.size, p.length) for p in fine.parts()] == [
        ("open (Gamma1)", 8, 1.0),
        ("wall (Gamma2)", 24, 3.0),
        ("bottom", 8, 1.0),
        ("left", 8, 1.0),
        ("right", 8, 1.0),
        ("top", 8, 1.0),
    ]
    assert sorted(fine.groups) == ["bottom", "left", "right", "top"]
    partial = fs.Domain(square("left", "top"), open="top")
    assert [(p.name, p.length) for p in partial.parts()] == [
        ("open (Gamma1)", 1.0),
        ("wall (Gamma2)", 3.0),
        ("left", 1.0),
        ("top", 1.0),
    ]


def test_open_part_weights_split_shared_nodes():
    from femsand.mesh.domain import open_part_weights

    m = square()
    x, y = m.p

    def at(px, py):
        return int(np.argmin(np.hypot(x - px, y - py)))

    dom = fs.Domain(m, open=["left", "bottom"])
    w = open_part_weights(dom)
    assert sorted(w) == ["bottom", "left"]
    assert all(v.shape == (25,) for v in w.values())
    assert w["left"][at(0, 0)] == 0.5 and w["bottom"][at(0, 0)] == 0.5  # shared corner
    assert w["left"][at(0, 1)] == 1.0 and w["bottom"][at(0, 1)] == 0.0  # top is a wall
    assert w["bottom"][at(1, 0)] == 1.0 and w["left"][at(1, 0)] == 0.0
    left = np.isclose(x, 0)
    np.testing.assert_array_equal(w["left"][left & (y > 0)], 1.0)
    np.testing.assert_array_equal(w["left"][~left], 0.0)
    total = w["left"] + w["bottom"]
    np.testing.assert_array_equal(total[dom.open_nodes], 1.0)
    assert total.sum() == dom.open_nodes.size == 9
    # open facets in no named group form the part "open"
    part = fs.Domain(square("left"), open="all")
    w = open_part_weights(part)
    assert sorted(w) == ["left", "open"]
    assert w["left"][at(0, 0)] == 0.5 and w["open"][at(0, 0)] == 0.5
    assert w["open"][at(1, 1)] == 1.0 and w["left"][at(0, 0.5)] == 1.0
    assert w["left"].sum() == 4.0 and w["open"].sum() == 12.0
    # a group that is partly open counts only with its open facets
    half = fs.Domain(m, open=lambda x, y: (y < 1e-9) & (x < 0.5))
    w = open_part_weights(half)
    assert sorted(w) == ["bottom"]
    np.testing.assert_array_equal(np.nonzero(w["bottom"])[0], half.open_nodes)
    assert w["bottom"].sum() == 3.0
    # no groups: one part; no open boundary at all: one empty part
    w = open_part_weights(fs.Domain(skfem.MeshTri().refined(2)))
    assert sorted(w) == ["open"] and w["open"].sum() == 16.0
    w = open_part_weights(fs.Domain(m, open=[], wall="all"))
    assert sorted(w) == ["open"] and w["open"].shape == (25,) and not w["open"].any()
