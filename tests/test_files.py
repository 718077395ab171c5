"""Result files: whole or nothing, the process's umask honoured, a failed write named."""

import errno
import os

import pytest

from mwip._files import save_with, write_file


@pytest.mark.parametrize("umask", [0o022, 0o077, 0o002])
def test_a_result_file_gets_the_umask_permissions(tmp_path, umask):
    old = os.umask(umask)
    try:
        path = write_file(tmp_path / "table.csv", "a,b\n")
    finally:
        os.umask(old)
    assert (path.stat().st_mode & 0o777) == (0o666 & ~umask)


def test_a_failed_write_names_the_file_and_keeps_the_old_one(tmp_path):
    path = tmp_path / "summary.md"
    path.write_text("before\n")

    def full_disk(tmp):
        tmp.write_text("half")
        raise OSError(errno.ENOSPC, "No space left on device", str(tmp))

    with pytest.raises(OSError, match="cannot write .*summary.md.*No space left on device"):
        save_with(path, full_disk)
    assert path.read_text() == "before\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["summary.md"]  # no temporary left


def test_a_missing_folder_names_the_file(tmp_path):
    with pytest.raises(OSError, match="cannot write .*nowhere.*out.txt"):
        write_file(tmp_path / "nowhere" / "out.txt", "x")
