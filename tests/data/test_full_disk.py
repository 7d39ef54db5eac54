"""`advae-hub render` and `advae-hub summary` into a root on a filesystem that is full (a real small tmpfs)."""

from advae_hub.cli import main

from ..helpers import MINI
from ..utils.chunked_worker import fill_up, small_tmpfs


def test_render_and_summary_on_a_full_disk_say_so_in_one_line(tmp_path, capsys):
    with small_tmpfs(tmp_path / "full", "64k") as mnt:
        fill_up(mnt)
        root = mnt / "mini"
        for command in ("render", "summary"):
            assert main([command, MINI, "--root", str(root)]) == 2
            err = capsys.readouterr().err
            lines = [line for line in err.splitlines() if "error:" in line]
            assert "Traceback" not in err and len(lines) == 1, err
            assert lines[0].startswith(f"advae-hub {command}: error: no space left on the filesystem of {root} ")
            # the space needed, estimated from the recipe before any chunk exists: 6 chunks of 40 scenes
            assert "needs about" in lines[0] and "6 of 6 chunks left to build" in lines[0], lines[0]
