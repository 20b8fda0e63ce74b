"""files.Outputs / atomic_path: output files all together or none, with the
usual mode."""

from __future__ import annotations

import os
import stat

import pytest

from cadadapt.errors import GridWriteError
from cadadapt.files import Outputs, atomic_path, atomic_write_text


def mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


@pytest.fixture
def umask_027():
    old = os.umask(0o027)
    yield
    os.umask(old)


def test_commit_renames_every_output_with_the_usual_mode(tmp_path, umask_027):
    kept = tmp_path / "kept.txt"
    kept.write_text("old")
    os.chmod(kept, 0o604)
    with Outputs() as out:
        a = out.stage(tmp_path / "new" / "a.json")
        b = out.stage(kept)
        # Hidden, beside the target, with the target's suffix.
        assert a.parent == tmp_path / "new" and a.name.startswith(".a.json.") and a.suffix == ".json"
        a.write_text("A")
        b.write_text("B")
        assert kept.read_text() == "old" and not (tmp_path / "new" / "a.json").exists()
        out.commit()
    assert (tmp_path / "new" / "a.json").read_text() == "A" and kept.read_text() == "B"
    assert mode(tmp_path / "new" / "a.json") == 0o640      # 0o666 less the umask, not mkstemp's 0o600
    assert mode(kept) == 0o604                             # the mode of the file it replaced
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["a.json", "kept.txt", "new"]


def test_an_error_leaves_no_output_and_names_the_target(tmp_path):
    keep = tmp_path / "keep.vtu"
    keep.write_bytes(b"old")
    with pytest.raises(ValueError) as e:
        with Outputs() as out:
            a = out.stage(tmp_path / "x" / "y" / "a.json")
            b = out.stage(keep)
            a.write_text("half")
            raise ValueError(f"{b}: disk on fire")
    assert str(e.value) == f"{keep}: disk on fire"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.vtu"] and keep.read_bytes() == b"old"
    with Outputs() as out:                                 # no commit: no output either
        out.stage(tmp_path / "c.txt").write_text("C")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.vtu"]


def test_refused_targets_before_anything_is_made(tmp_path):
    src = tmp_path / "in.step"
    src.write_text("input")
    (tmp_path / "d.txt").mkdir()

    def no_txt(p):
        if p.suffix == ".txt":
            raise GridWriteError(f"{p}: no .txt here")

    for target, needle, check in ((src, "refusing to write onto an input file", None),
                                  (tmp_path / "d.txt", "is a folder", None),
                                  (tmp_path / "sub" / "r.txt", "no .txt here", no_txt),
                                  (tmp_path / "sub" / "twice.json", "given for two outputs", None)):
        with pytest.raises(GridWriteError, match=needle):
            with Outputs([src], error=GridWriteError) as out:
                out.stage(tmp_path / "sub" / "twice.json")
                out.stage(target, check=check)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.txt", "in.step"]


def test_a_staged_temporary_is_written_in_place(tmp_path, umask_027):
    with Outputs() as out:
        tmp = out.stage(tmp_path / "r.json")
        atomic_write_text(tmp, "{}\n")                     # no second temporary, no rename yet
        assert [p.name for p in tmp_path.iterdir()] == [tmp.name]
        out.commit()
    assert [p.name for p in tmp_path.iterdir()] == ["r.json"] and mode(tmp_path / "r.json") == 0o640
    # Alone, atomic_path is a transaction of its own.
    with pytest.raises(RuntimeError):
        with atomic_path(tmp_path / "n" / "p.png") as tmp:
            tmp.write_bytes(b"half")
            raise RuntimeError("renderer died")
    assert [p.name for p in tmp_path.iterdir()] == ["r.json"]
