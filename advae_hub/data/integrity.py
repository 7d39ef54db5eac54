"""Cheap checks that a LeRobot dataset folder is whole, run on load before LeRobot reads it.

LeRobot meets a missing metadata file by trying to download it (``OfflineModeIsEnabled`` offline), a deleted
data file only when a frame is read, and an old format with advice to convert it. These checks read only
``meta/info.json`` and a few columns of ``meta/episodes/``, and name the problem and the fix up front.
"""

from __future__ import annotations

import json
from pathlib import Path

from .writer import DatasetIntegrityError

EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"  # LeRobot v3.0's layout


def lerobot_codebase_version() -> str:
    """The dataset format version the installed LeRobot reads (``v3.0`` for lerobot 0.4 to 0.6)."""
    from lerobot.datasets.lerobot_dataset import CODEBASE_VERSION

    return CODEBASE_VERSION


def _major(version: str) -> int | None:
    try:
        return int(str(version).lstrip("v").split(".")[0])
    except ValueError:
        return None


def check_codebase_version(root: Path, info: dict, fix: str) -> None:
    """The dataset's format must have the major version the installed LeRobot reads."""
    import lerobot

    have, need = info.get("codebase_version"), lerobot_codebase_version()
    if have is not None and _major(have) == _major(need):
        return
    newer = have is not None and _major(have) is not None and _major(have) > _major(need)
    what = f"a LeRobot {have} dataset" if have else "a dataset without a codebase_version in meta/info.json"
    hint = (
        f"upgrade lerobot (pip install -U lerobot), or {fix}"
        if newer
        else f"{fix} (it is rendered by advae_hub: re-render it, do not convert it)"
    )
    raise DatasetIntegrityError(
        f"{root} is {what}, but the installed lerobot {getattr(lerobot, '__version__', '?')} reads {need} datasets: {hint}"
    )


def _sequence(n: int, chunks_size: int):
    """The first ``n`` (chunk, file) indices in the order LeRobot writes files."""
    c = f = 0
    for _ in range(n):
        yield c, f
        c, f = (c + 1, 0) if f == chunks_size - 1 else (c, f + 1)


def check_lerobot_files(root: str | Path, fix: str) -> dict:
    """Check ``root``'s format version and that every file its metadata lists exists: the episode metadata
    parquet files, the tasks table and every data and video file the episodes point at. Returns info.json.
    Raises DatasetIntegrityError naming the first missing file and ``fix`` (what to run)."""
    import pyarrow.parquet as pq

    root = Path(root)
    info_path = root / "meta" / "info.json"
    if not info_path.is_file():
        raise DatasetIntegrityError(f"{root}: meta/info.json is missing, so this is not a LeRobot dataset; {fix}")
    info = json.loads(info_path.read_text())
    check_codebase_version(root, info, fix)
    total = int(info.get("total_episodes", 0))
    if int(info.get("total_tasks", 0)) > 0 and not (root / "meta" / "tasks.parquet").is_file():
        raise DatasetIntegrityError(
            f"{root}: meta/tasks.parquet is missing (info.json counts {info['total_tasks']} tasks); {fix}"
        )
    videos = [k for k, f in info.get("features", {}).items() if f.get("dtype") == "video"]
    cols = ["episode_index", "data/chunk_index", "data/file_index"]
    cols += [f"videos/{k}/{x}" for k in videos for x in ("chunk_index", "file_index")]
    meta_files = sorted((root / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
    rows: list[dict] = []
    for p in meta_files:
        try:
            rows += pq.read_table(p, columns=cols).to_pylist()
        except Exception as e:  # truncated or foreign file
            raise DatasetIntegrityError(f"{root}: {p.relative_to(root)} cannot be read ({e}); {fix}") from None
    seen = {int(r["episode_index"]) for r in rows}
    lost = sorted(set(range(total)) - seen)
    if lost:
        present = {(int(p.parent.name.split("-")[1]), int(p.stem.split("-")[1])) for p in meta_files}
        chunks_size = int(info.get("chunks_size", 1000))
        gap = next((cf for cf in _sequence(len(present) + 1, chunks_size) if cf not in present), None)
        name = EPISODES_PATH.format(chunk_index=gap[0], file_index=gap[1]) if gap else "a meta/episodes parquet file"
        raise DatasetIntegrityError(
            f"{root}: {name} is missing: info.json counts {total} episodes, the episode metadata under meta/episodes "
            f"holds {len(seen)} (episodes {lost[:5]}{' ...' if len(lost) > 5 else ''} are gone); {fix}"
        )
    wanted: dict[str, list[int]] = {}
    for r in rows:
        ep = int(r["episode_index"])
        wanted.setdefault(
            info["data_path"].format(chunk_index=r["data/chunk_index"], file_index=r["data/file_index"]), []
        ).append(ep)
        for k in videos:
            path = info["video_path"].format(
                video_key=k, chunk_index=r[f"videos/{k}/chunk_index"], file_index=r[f"videos/{k}/file_index"]
            )
            wanted.setdefault(path, []).append(ep)
    for rel, eps in sorted(wanted.items()):
        if not (root / rel).is_file():
            raise DatasetIntegrityError(
                f"{root}: {rel} is missing (it holds episodes {sorted(eps)[:5]}{' ...' if len(eps) > 5 else ''}); {fix}"
            )
    return info
