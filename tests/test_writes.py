"""No write replaces a non-regular file or loses the old content.

Every save (``problems.save``, ``reduction.save``, ``hjb.save``, the cache, the study and paper
outputs) goes through an atomic replace: through a symlink to its target, never over a
directory, device, FIFO or socket, and on a failed write (a full disk: ``fsync`` raising
ENOSPC here) the old file is untouched and nothing is left behind. A study whose outputs
cannot be written exits 1 and says which.
"""

from __future__ import annotations

import errno
import json
import os
import stat
import textwrap

import numpy as np
import pytest

import hjb
import problems
import reduction
from hjb.testing import linear_quadratic


@pytest.fixture(scope="module")
def objects():
    p = problems.burgers(n=8)
    basis = reduction.riccati_basis(p, 2)
    lq = linear_quadratic([[0, 1], [-0.5, -0.2]], [[0], [1]], np.eye(2), [[1.0]], discount=0.5)
    sol = hjb.solve_polynomial(lq.f, lq.g, ([-1, -1], [1, 1]), np.linspace(-1, 1, 5)[:, None],
                               discount=0.5, settings=hjb.PolynomialSettings(degree=2, progress=False))
    return {"problems": (problems.save, problems.load, p),
            "reduction": (reduction.save, reduction.load, basis),
            "hjb": (hjb.save, hjb.load, sol)}


SAVERS = ["problems", "reduction", "hjb"]


def _mode(path):
    return os.lstat(path).st_mode


@pytest.fixture
def device(tmp_path):
    """A character device of its own (a copy of /dev/null's node, never /dev/null itself: a
    regression must not replace the system's device)."""
    path = tmp_path / "null.npz"
    try:
        os.mknod(path, stat.S_IFCHR | 0o666, os.makedev(1, 3))
    except (PermissionError, OSError) as exc:
        pytest.skip(f"cannot create a character device here ({exc})")
    return path


@pytest.mark.parametrize("saver", SAVERS)
def test_a_character_device_is_refused_and_kept(objects, saver, device):
    save, _, obj = objects[saver]
    with pytest.raises(ValueError, match=rf"path='{device}' is a character device, not a regular "
                                         r"file; a save would replace it"):
        save(obj, device)
    assert stat.S_ISCHR(_mode(device))


@pytest.mark.parametrize("saver", SAVERS)
def test_a_fifo_and_a_directory_are_refused_and_kept(objects, saver, tmp_path):
    save, _, obj = objects[saver]
    fifo = tmp_path / "pipe.npz"
    os.mkfifo(fifo)
    with pytest.raises(ValueError, match=r"is a FIFO \(named pipe\), not a regular file"):
        save(obj, fifo)
    assert stat.S_ISFIFO(_mode(fifo))
    folder = tmp_path / "dir.npz"
    folder.mkdir()
    with pytest.raises(ValueError, match=r"is a directory, not a regular file"):
        save(obj, folder)
    assert folder.is_dir() and sorted(p.name for p in tmp_path.iterdir()) == ["dir.npz", "pipe.npz"]


@pytest.mark.parametrize("saver", SAVERS)
def test_a_symlink_is_written_through_to_its_target(objects, saver, tmp_path):
    save, load, obj = objects[saver]
    target = tmp_path / "real" / "file.npz"
    target.parent.mkdir()
    target.write_bytes(b"old content")
    link = tmp_path / "link.npz"
    link.symlink_to(target)
    save(obj, link)
    assert link.is_symlink() and os.readlink(link) == str(target)
    assert target.read_bytes() != b"old content"
    load(target), load(link)  # both read the new file
    assert sorted(p.name for p in target.parent.iterdir()) == ["file.npz"]  # no temporary left


@pytest.mark.parametrize("saver", SAVERS)
def test_a_symlink_to_a_device_is_refused(objects, saver, tmp_path, device):
    save, _, obj = objects[saver]
    link = tmp_path / "link.npz"
    link.symlink_to(device)
    with pytest.raises(ValueError, match=rf"'{device}' \(the target of the symlink .*link.npz'\) is a "
                                         r"character device"):
        save(obj, link)
    assert link.is_symlink() and stat.S_ISCHR(_mode(device))


@pytest.mark.parametrize("saver", SAVERS)
def test_a_full_disk_keeps_the_old_file_and_leaves_nothing(objects, saver, tmp_path, monkeypatch):
    save, load, obj = objects[saver]
    path = tmp_path / "x.npz"
    save(obj, path)
    before = path.read_bytes()

    def full(fd):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "fsync", full)
    with pytest.raises(OSError, match="No space left on device"):
        save(obj, path)
    assert path.read_bytes() == before and [p.name for p in tmp_path.iterdir()] == ["x.npz"]


USER_FILE = textwrap.dedent('''
    import casadi as ca
    import numpy as np
    import problems


    def affine():
        mesh = problems.Mesh1D.dirichlet(0.0, 1.0, n=12)
        w, u = ca.SX.sym("w", mesh.n), ca.SX.sym("u")
        rhs = 0.1 * (mesh.second_derivative() @ w) + 0.3 * ca.sin(w) + mesh.indicator(0.2, 0.5) * u
        z = mesh.average_weights(0.5, 0.9) @ w
        return problems.Problem(state=w, control=u, rhs=rhs, cost=10 * z**2 + 0.05 * u**2, output=z,
                                discount=0.5, control_bounds=(-2.0, 2.0), mesh=mesh, name="sine",
                                initial_states={"bump": 0.5 * np.sin(np.pi * mesh.x)})
''')
ARGS = ["--methods", "Ricc", "--ranks", "2", "--controls", "11", "--T", "1", "--hold", "0.1", "--dt",
        "0.05", "--solver", "polynomial", "--minimizer", "exact", "--degree", "4", "--jobs", "1",
        "--no-progress"]


def test_a_study_on_a_full_disk_exits_1_and_keeps_the_old_outputs(tmp_path, capsys, monkeypatch):
    from workbench.cli import main

    (tmp_path / "my_pde.py").write_text(USER_FILE)
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "out"
    assert main(["study", "my_pde.py:affine", *ARGS, "--out", str(out)]) == 0, capsys.readouterr().err
    capsys.readouterr()
    old = {name: (out / name).read_bytes() for name in ("study.json", "report.md")}
    assert all(old.values()) and json.loads(old["study.json"])

    def full(fd):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "fsync", full)
    code = main(["study", "my_pde.py:affine", *ARGS, "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 1, err
    assert f"could not write the JSON {out / 'study.json'}: No space left on device" in err
    assert f"could not write the report {out / 'report.md'}: No space left on device" in err
    assert "output(s) could not be written" in err and "run the same command again" in err
    for name, data in old.items():
        assert (out / name).read_bytes() == data  # not truncated, not 0 bytes
    assert not [p for p in out.iterdir() if p.name.endswith(".tmp")]
