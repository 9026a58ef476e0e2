"""ParaView (VTP/PVD) and OVITO (extended XYZ) files read back and compared with the records."""

import os
import xml.etree.ElementTree as ET

import numpy as np
import pytest

import jaxgran as jg
from jaxgran import io

N, K = 3, 2


def _scene():
    return jg.Scene(radius=np.array([0.5e-3, 0.5e-3, 0.6e-3]), mass=np.full(N, 1e-6),
                    walls=jg.Walls(left=0.0, right=5e-3, bottom=0.0))


def _records(contacts=True):
    rng = np.random.default_rng(1)
    rec = {"t": np.array([0.0, 1e-3, 2e-3]), "t_bins": np.array([0.0, 1e-3, 2e-3]),
           "x": rng.uniform(1e-3, 4e-3, (K + 1, N, 2)), "v": rng.standard_normal((K + 1, N, 2)),
           "omega": rng.standard_normal((K + 1, N)), "impacts": np.array([[1, 2, 0], [0, 3, 1]], np.int32)}
    if contacts:
        rec.update(contact_frame=np.array([1, 2, 2], np.int32), contact_i=np.array([0, 0, 2], np.int32),
                   contact_j=np.array([1, 2, -3], np.int32),
                   contact_n=np.array([[1.0, 0.0], [0.6, 0.8], [0.0, 1.0]]),
                   contact_pn=np.array([1e-6, 2e-6, 3e-6]), contact_pt=np.array([0.0, -1e-7, 5e-8]))
    return rec


def _arrays(node):
    """{Name: (values, components)} of the DataArrays under an XML node."""
    out = {}
    for da in node.iter("DataArray"):
        kind = int if da.get("type").startswith("Int") else float
        vals = np.array([kind(s) for s in (da.text or "").split()])
        c = int(da.get("NumberOfComponents", "1"))
        out[da.get("Name")] = vals.reshape(-1, c) if c > 1 else vals
    return out


def _pvd(path):
    root = ET.parse(path).getroot()
    assert root.get("type") == "Collection"
    return [(float(d.get("timestep")), d.get("file")) for d in root.iter("DataSet")]


def test_vtk_pvd_lists_one_vtp_per_frame_with_its_time(tmp_path):
    rec = _records()
    paths = io.export_vtk(tmp_path / "out" / "run", _scene(), rec)
    assert paths[0] == str(tmp_path / "out" / "run.pvd")
    entries = _pvd(paths[0])
    assert [t for t, _ in entries] == rec["t"].tolist()
    assert all(os.path.exists(tmp_path / "out" / f) for _, f in entries)


def test_vtp_points_and_point_data_match_the_records(tmp_path):
    rec = _records()
    io.export_vtk(tmp_path / "run", _scene(), rec)
    for k, (_, name) in enumerate(_pvd(tmp_path / "run.pvd")):
        piece = ET.parse(tmp_path / name).getroot().find("PolyData/Piece")
        assert piece.get("NumberOfPoints") == str(N) and piece.get("NumberOfVerts") == str(N)
        pts = _arrays(piece.find("Points"))["Points"]
        np.testing.assert_array_equal(pts[:, :2], rec["x"][k])
        np.testing.assert_array_equal(pts[:, 2], 0.0)
        data = _arrays(piece.find("PointData"))
        np.testing.assert_array_equal(data["radius"], _scene().radius)     # radius, not diameter
        np.testing.assert_array_equal(data["velocity"][:, :2], rec["v"][k])
        np.testing.assert_array_equal(data["spin"], rec["omega"][k])
        want = np.zeros(N) if k == 0 else rec["impacts"][k - 1]
        np.testing.assert_array_equal(data["impacts"], want)


def test_vtp_contact_network_has_a_line_per_contact_with_its_impulses(tmp_path):
    rec, scene = _records(), _scene()
    paths = io.export_vtk(tmp_path / "run", scene, rec)
    assert str(tmp_path / "run_contacts.pvd") in paths
    entries = _pvd(tmp_path / "run_contacts.pvd")
    k = 2
    piece = ET.parse(tmp_path / entries[k][1]).getroot().find("PolyData/Piece")
    assert piece.get("NumberOfLines") == "2"
    pts = _arrays(piece.find("Points"))["Points"][:, :2]
    conn = _arrays(piece.find("Lines"))["connectivity"].reshape(-1, 2)
    cells = _arrays(piece.find("CellData"))
    np.testing.assert_array_equal(cells["normal_impulse"], [2e-6, 3e-6])
    np.testing.assert_array_equal(cells["tangential_impulse"], [-1e-7, 5e-8])
    np.testing.assert_array_equal(cells["j"], [2, -3])
    x = rec["x"][k]
    np.testing.assert_allclose(pts[conn[0]], [x[0], x[2]])
    # a wall contact ends at the contact point on the floor: the centre minus r n
    np.testing.assert_allclose(pts[conn[1]], [x[2], x[2] - scene.radius[2] * np.array([0.0, 1.0])])
    # frame 0 carries no contacts
    piece0 = ET.parse(tmp_path / entries[0][1]).getroot().find("PolyData/Piece")
    assert piece0.get("NumberOfLines") == "0"


def test_vtk_without_contacts_writes_no_network(tmp_path):
    paths = io.export_vtk(tmp_path / "run", _scene(), _records(contacts=False))
    assert not any("contacts" in os.path.basename(p) for p in paths)


def test_vtk_leaves_no_temporary_files(tmp_path):
    paths = io.export_vtk(tmp_path / "run", _scene(), _records())
    assert sorted(os.listdir(tmp_path)) == sorted(os.path.basename(p) for p in paths)


def test_vtk_prefix_must_be_a_path():
    with pytest.raises(TypeError, match="prefix"):
        io.export_vtk(3, _scene(), _records())


def test_export_checks_the_records_match_the_scene(tmp_path):
    scene = _scene().replace(radius=np.full(4, 5e-4), mass=np.full(4, 1e-6))
    with pytest.raises(ValueError, match="N = 4"):
        io.export_xyz(tmp_path / "a.xyz", scene, _records())


def _read_xyz(path):
    """A small extended-XYZ reader: [(comment dict, {property: array})] per frame."""
    frames, lines = [], open(path).read().splitlines()
    at = 0
    while at < len(lines):
        n = int(lines[at])
        comment = dict(tok.split("=", 1) for tok in lines[at + 1].replace('pbc="F F F"', "pbc=FFF").split())
        spec = comment["Properties"].split(":")
        rows = [ln.split() for ln in lines[at + 2:at + 2 + n]]
        props, col = {}, 0
        for name, kind, width in zip(spec[0::3], spec[1::3], spec[2::3]):
            width = int(width)
            cols = [r[col:col + width] for r in rows]
            props[name] = np.array(cols, dtype=str if kind == "S" else float).squeeze(-1) if width == 1 \
                else np.array(cols, dtype=float)
            col += width
        frames.append((comment, props))
        at += 2 + n
    return frames


def test_xyz_frames_hold_the_records_with_ovito_properties(tmp_path):
    rec, scene = _records(), _scene()
    path = io.export_xyz(tmp_path / "sub" / "run.xyz", scene, rec)
    frames = _read_xyz(path)
    assert len(frames) == K + 1
    for k, (comment, p) in enumerate(frames):
        assert float(comment["Time"]) == rec["t"][k]
        np.testing.assert_array_equal(p["pos"][:, :2], rec["x"][k])
        np.testing.assert_array_equal(p["velo"][:, :2], rec["v"][k])
        np.testing.assert_array_equal(p["omega"][:, 2], rec["omega"][k])
        np.testing.assert_array_equal(p["radius"], scene.radius)
        assert p["species"].tolist() == ["S0", "S0", "S1"]
