"""The README's "New object sets" walk-through, with the CLI only, at tiny size: render a dataset file (and its
held-out evaluation file), fine-tune a zoo model on it (the zoo model is built from its recipe on a miss), and
evaluate under the file's own conditions."""

import json
import shutil
from pathlib import Path

import pytest

from advae_hub.cli import main

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "novel-shapes"


def _tiny_copy(src: Path, dest: Path, n_scenes: int) -> Path:
    text = src.read_text()
    lines = [f"n_scenes: {n_scenes}" if line.startswith("n_scenes:") else
             "chunk_size: 20" if line.startswith("chunk_size:") else line for line in text.splitlines()]
    dest.write_text("\n".join(lines) + "\n")
    return dest


@pytest.mark.slow
def test_new_object_set_end_to_end_with_the_cli(tmp_path, mini, capsys):
    work = tmp_path / "novel"
    work.mkdir()
    shutil.copy(EXAMPLE / "torus.obj", work / "torus.obj")
    train_file = _tiny_copy(EXAMPLE / "dataset.yaml", work / "dataset.yaml", 40)
    eval_file = _tiny_copy(EXAMPLE / "eval.yaml", work / "eval.yaml", 60)
    root = tmp_path / "data"
    for f, name in ((train_file, "novel-shapes"), (eval_file, "novel-shapes-eval")):
        assert main(["render", str(f), "--root", str(root / name)]) == 0
        lock = json.loads(Path(f"{f}.lock.json").read_text())  # the first render pins the geometry
        assert lock["name"] == f"my-lab/{name}" and len(lock["checksum"]) == 64
    assert main(["summary", str(train_file), "--root", str(root / "novel-shapes"), "--out", str(tmp_path / "summary")]) == 0
    capsys.readouterr()
    from advae_hub.models.zoo import installed_path

    shutil.rmtree(installed_path("test-advae-tiny"), ignore_errors=True)  # whatever an earlier test installed
    # test-advae-tiny is in no cache and the Hub is unreachable: --from builds it from its registered recipe
    assert main(["finetune", "--from", "test-advae-tiny", "--dataset", str(train_file), "--root", str(root / "novel-shapes"),
                 "--max-steps", "4", "--batch-size", "8", "--output-dir", str(tmp_path / "ft")]) == 0
    out = capsys.readouterr().out
    assert "test-advae-tiny is not cached and the Hub is unreachable; building it" in out
    tuned = json.loads((tmp_path / "ft" / "model" / "config.json").read_text())
    assert tuned["dataset"] == "my-lab/novel-shapes"
    assert main(["eval", "--models", "test-advae-tiny", f"tuned={tmp_path / 'ft' / 'model'}", "--dataset", str(eval_file),
                 "--root", str(root / "novel-shapes-eval"), "--no-finetune", "--max-train-scenes", "30",
                 "--max-test-scenes", "30", "--head.epochs=2", "--knn_train_per_type=40", "--probe_pairs=100",
                 "--tsne_arrangements=10", "--output-dir", str(tmp_path / "eval")]) == 0
    results = json.loads((tmp_path / "eval" / "results.json").read_text())
    # the file's own condition 1 beside condition 0; the paper's conditions name objects this catalog lacks
    assert sorted(results["splits"]) == ["0", "1"]
    assert results["splits"]["1"]["test_objects"] == "orange_torus, blue_cone"
    assert {"tuned/frozen", "test-advae-tiny/frozen", "displacement/frozen"} <= set(results["selection"])
    report = (tmp_path / "eval" / "report.md").read_text()
    assert "my-lab/novel-shapes-eval@v1.0" in report and "Too small for a reliable figure" in report
    # the fine-tuned encoder is refused on the scenes it was fine-tuned on
    assert main(["eval", "--models", f"tuned={tmp_path / 'ft' / 'model'}", "--dataset", str(train_file),
                 "--root", str(root / "novel-shapes"), "--no-finetune"]) == 2
    assert "trained on my-lab/novel-shapes" in capsys.readouterr().err
