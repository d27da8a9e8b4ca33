"""``nvsmask3d eval`` without AP (a vocabulary the ground truth cannot score) on the trained demo: the table and the
labels CSV (rows = results.json's labels), CLIP's softmax as the score, the exported features, and ``nvsmask3d
query --features`` ranking from them exactly as a query through CLIP's image tower does."""

from __future__ import annotations

import csv
import json
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch

#: Oracle proposals, 3 reference views and one interpolated view between each pair: seconds on CPU.
FAST = ["--proposals", "gt", "--top-k", "3", "--n-interp", "1"]
WORDS = "chair, table, zebra"  # zebra is no Replica class: no AP


def _command(*args: str) -> SimpleNamespace:
    """The command as the console script runs it, its output captured (a module fixture cannot use capsys)."""
    import tyro

    from nvsmask3d.console import CONSOLE
    from nvsmask3d.scripts.cli import Commands, run

    with CONSOLE.capture() as capture:
        run(tyro.cli(Commands, args=[str(a) for a in args]))
    return SimpleNamespace(lines=[line for line in capture.get().splitlines() if line.strip()])


def _csv(path: Path):
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


@pytest.fixture(scope="module")
def unscored(tiny_trained_demo, tiny_clip_args, tmp_path_factory):
    out = tmp_path_factory.mktemp("unscored")
    _, config = tiny_trained_demo
    r = _command("eval", "--load-config", config, "--vocabulary", WORDS, "--output", out / "r.json",
                 "--export-features", out / "features", *FAST, *tiny_clip_args)
    return SimpleNamespace(out=out, config=config, lines=r.lines, report=json.loads((out / "r.json").read_text()))


def test_no_ap_prints_the_table_and_writes_the_csv_of_the_labels(unscored) -> None:
    report, out = unscored.report, unscored.out
    assert report["results"] is None
    assert report["labels_csv"] == str(out / "r_labels.csv")
    instances = report["scenes"]["demo"]["instances"]
    rows = _csv(out / "r_labels.csv")
    assert list(rows[0]) == ["scene", "proposal", "class", "label_id", "score", "points", "reference_views",
                             "interpolated_views"]
    assert len(rows) == len(instances) == report["scenes"]["demo"]["labelled"] > 0
    as_json = sorted((i["id"], i["label"], i["label_id"], i["score"]) for i in instances)
    assert sorted((int(r["proposal"]), r["class"], int(r["label_id"]), float(r["score"])) for r in rows) == as_json
    assert {r["scene"] for r in rows} == {"demo"}
    assert [float(r["score"]) for r in rows] == sorted((i["score"] for i in instances), reverse=True)
    assert all(int(r["reference_views"]) >= 1 for r in rows) and any(int(r["interpolated_views"]) for r in rows)
    # the table: the same rows, in the same order, the score to 3 decimals
    header = next(line for line in unscored.lines if "┃" in line)
    assert [c.strip() for c in header.split("┃")[1:-1]] == ["proposal", "class", "score", "points",
                                                            "reference views", "interpolated views"]
    body = [[c.strip() for c in line.split("│")[1:-1]] for line in unscored.lines if line.startswith("│")]
    assert body == [[r["proposal"], r["class"], f"{float(r['score']):.3f}", r["points"], r["reference_views"],
                     r["interpolated_views"]] for r in rows[:40]]
    assert any(line.startswith("No AP computed: 'zebra' is not a class") and line.endswith(
        f"{out / 'r.json'} and {out / 'r_labels.csv'}") for line in unscored.lines)


def test_without_ap_the_score_is_clips_softmax_and_recorded_so(unscored) -> None:
    from nvsmask3d.data.proposal_features import read_scene_features
    from nvsmask3d.features.clip import TINY_TEST_MODEL, build_encoder
    from nvsmask3d.features.labels import classify
    from nvsmask3d.settings.clip_options import ClipConfig

    report = unscored.report
    assert (report["config"]["confidence"], report["config"]["sources"]["confidence"]) == ("softmax", "no-ap")
    assert report["scenes"]["demo"]["settings"]["confidence"] == "softmax"
    exported = read_scene_features(unscored.out / "features" / "demo_features.npy")
    encoder = build_encoder(ClipConfig(model=TINY_TEST_MODEL, pretrained=None, device="cpu"))
    text = encoder.encode_text(["chair", "table", "zebra"])
    c = classify(torch.from_numpy(exported.features), torch.from_numpy(exported.has_feature), text,
                 torch.tensor([0, 1, 2]), confidence="softmax")
    row_of = {int(i): m for m, i in enumerate(exported.proposal_ids.tolist())}
    instances = report["scenes"]["demo"]["instances"]
    assert [int(c.label_ids[row_of[i["id"]]]) for i in instances] == [i["label_id"] for i in instances]
    assert [i["score"] for i in instances] == pytest.approx([float(c.scores[row_of[i["id"]]]) for i in instances],
                                                            abs=1e-6)
    assert torch.allclose(c.probabilities[c.valid].sum(dim=1), torch.ones(int(c.valid.sum())), atol=1e-6)
    assert all(1 / 3 < i["score"] <= 1 for i in instances)


def test_exported_features_are_every_proposal_in_proposal_order(unscored) -> None:
    from nvsmask3d.data.ownership import FEATURES, owner_kind
    from nvsmask3d.data.proposal_features import read_scene_features
    from nvsmask3d.settings.clip_options import ClipConfig
    from nvsmask3d.settings.identity import clip_weights_identity

    folder = unscored.out / "features"
    assert owner_kind(folder) == FEATURES
    assert sorted(p.name for p in folder.iterdir()) == [".nvsmask3d-owner.json", "demo_features.json",
                                                        "demo_features.npy"]
    exported = read_scene_features(folder / "demo_features.json")
    assert exported.features.dtype.name == "float32" and exported.features.shape[1] == 32  # the tiny model's D
    assert exported.proposal_ids.tolist() == sorted(exported.proposal_ids.tolist())
    scene = unscored.report["scenes"]["demo"]
    assert len(exported.proposal_ids) == scene["proposals"] and int(exported.has_feature.sum()) == scene["labelled"]
    rows = {int(r["proposal"]): r for r in _csv(unscored.out / "r_labels.csv")}
    for m, i in enumerate(exported.proposal_ids.tolist()):
        if i in rows:
            assert [int(rows[i][k]) for k in ("points", "reference_views", "interpolated_views")] == [
                int(exported.points[m]), int(exported.reference_views[m]), int(exported.interpolated_views[m])]
    assert exported.settings == scene["settings"]
    from nvsmask3d.features.clip import TINY_TEST_MODEL

    assert exported.clip["weights"] == clip_weights_identity(ClipConfig(model=TINY_TEST_MODEL, pretrained=None))


def test_a_query_from_exported_features_equals_one_through_clip(unscored, tiny_trained_demo, monkeypatch) -> None:
    from nvsmask3d.data.proposal_features import read_scene_features
    from nvsmask3d.eval.labelling import scene_features
    from nvsmask3d.features.clip import TINY_TEST_MODEL, build_encoder
    from nvsmask3d.features.labels import query
    from nvsmask3d.scene import load_trained_scene
    from nvsmask3d.settings.clip_options import ClipConfig
    from nvsmask3d.settings.eval_options import EvalConfig

    encoder = build_encoder(ClipConfig(model=TINY_TEST_MODEL, pretrained=None, device="cpu"))
    trained = load_trained_scene(unscored.config)
    with torch.no_grad():  # through CLIP's image tower, not the cache
        sf = scene_features(trained, encoder, EvalConfig(proposals="gt", top_k=3, n_interp=1, use_cache=False))
    assert not sf.cached
    exported = read_scene_features(unscored.out / "features" / "demo_features.npy")
    assert sf.proposals.source_index.tolist() == exported.proposal_ids.tolist()
    for text in ("a chair", "zebra"):
        through_clip = query(sf.fused.features, sf.fused.has_features, encoder, text)
        from_file = query(torch.from_numpy(exported.features), torch.from_numpy(exported.has_feature), encoder, text)
        assert [m for m, _ in from_file] == [m for m, _ in through_clip] and len(from_file) > 1
        assert [s for _, s in from_file] == pytest.approx([s for _, s in through_clip], abs=1e-6)


def test_query_features_reads_no_image_and_prints_the_scenes_ranking(unscored, cli, tiny_clip_args,
                                                                      monkeypatch) -> None:
    from nvsmask3d.features.clip import ClipEncoder

    npy = unscored.out / "features" / "demo_features.npy"
    through_scene = cli("query", "--load-config", unscored.config, "--text", "a chair", "--top", "4", *FAST,
                        *tiny_clip_args)
    assert through_scene.code == 0, through_scene.text

    def no_image(*_args, **_kwargs):
        raise AssertionError("an image pass")

    monkeypatch.setattr(ClipEncoder, "encode_images", no_image)
    monkeypatch.setattr(ClipEncoder, "encode_prompts", no_image)
    r = cli("query", "--features", npy, "--text", "a chair", "--top", "4", *tiny_clip_args)
    assert r.code == 0, r.text
    table = [line for line in r.lines if line.startswith(("┃", "│"))]
    assert len(table) == 5 and table == [line for line in through_scene.lines if line.startswith(("┃", "│"))]
    # the PLY needs the scene's points
    ply = unscored.out / "q.ply"
    r = cli("query", "--features", npy, "--text", "a chair", "--output", ply, *tiny_clip_args)
    assert r.code == 2 and r.lines == [f"error: --output {ply}: the PLY needs the scene's points; pass --load-config "
                                       "(the run's config.yml) too, or drop --output"]
    r = cli("query", "--features", npy, "--load-config", unscored.config, "--text", "a chair", "--output", ply,
            *tiny_clip_args)
    assert r.code == 0, r.text
    assert ply.is_file()


def test_query_refuses_features_of_another_clip(unscored, cli, tiny_clip_args) -> None:
    from nvsmask3d.features.clip import TINY_TEST_MODEL

    npy = unscored.out / "features" / "demo_features.npy"
    r = cli("query", "--features", npy, "--text", "a chair", *tiny_clip_args, "--clip.seed", "1")
    assert r.code == 2 and r.lines == [
        f"error: --features {npy}: made with CLIP {TINY_TEST_MODEL} random weights (seed 0), not with "
        f"{TINY_TEST_MODEL} random weights (seed 1), which the --clip.* options name; pass the --clip.* options it "
        "was exported with (its JSON's clip.weights)"]


def test_where_ap_is_computed_the_papers_confidence_stays_and_the_csv_is_written(unscored, tiny_clip_args) -> None:
    out = unscored.out / "scored"
    r = _command("eval", "--load-config", unscored.config, "--output", out / "results.json", *FAST, *tiny_clip_args)
    report = json.loads((out / "results.json").read_text())
    assert report["results"] is not None
    assert (report["config"]["confidence"], report["config"]["sources"]["confidence"]) == ("one", "protocol")
    rows = _csv(out / "results_labels.csv")
    assert report["labels_csv"] == str(out / "results_labels.csv")
    instances = report["scenes"]["demo"]["instances"]
    assert [(int(r["proposal"]), r["class"], float(r["score"])) for r in rows] == [
        (i["id"], i["label"], 1.0) for i in instances]  # every score 1.0: proposal order
    assert not any(line.startswith("Labelled proposals") for line in r.lines)
