"""The report's target rows, from a results dict as evaluate writes it."""

from advae_hub.eval.report import target_rows


def _row(mean: float) -> dict:
    return {"mean": mean, "ci95": [mean - 0.01, mean + 0.01], "ci95_t": [mean - 0.01, mean + 0.01], "n_seeds": 5}


def _results(transfer_mean: float) -> dict:
    leak = {"knn_accuracy": _row(0.3), "mlp_accuracy": _row(0.45), "fresh_adversary_relative_error": _row(0.95)}
    return {
        "selection": {"inv/frozen": {c: _row(0.95) for c in "012"}},
        "leakage": {"inv": leak},
        "relation_probe": {"inv": {"accuracy": _row(0.97)}},
        "transfer": {
            "advae-hub/tabletop-relations-novel@v1.0": {
                "rows": {"displacement/frozen": {"mean": 0.95}, "inv/frozen": _row(transfer_mean)}
            }
        },
    }


def test_transfer_targets_are_read_against_displacement_on_each_held_out_set():
    def transfer_row(mean):
        rows = target_rows(_results(mean), "inv", "dvae")["rows"]
        (row,) = [r for r in rows if r["target"].startswith("transfer to")]
        return row

    below, level = transfer_row(0.937), transfer_row(0.95)
    assert below["target"] == "transfer to advae-hub/tabletop-relations-novel@v1.0 >= displacement (95.0 %)"
    assert (below["met"], level["met"]) == (False, True)
    assert below["measured"] == "93.7 [92.7, 94.7]"
