import meshio
import numpy as np
import pytest
import skfem

import femsand as fs
from femsand.cli import bundled_mesh
from femsand.errors import BoundaryError, MeshError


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
