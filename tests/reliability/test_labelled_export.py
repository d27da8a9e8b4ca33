"""``nvsmask3d export`` on the trained demo scene with oracle proposals and an encoder double (labels = the ground
truth): the PLYs open in plyfile and Open3D with the scene's exact instances and classes, the splat PLY has
nerfstudio's layout and the class colours, the label cache of ``eval`` is used (and refused when torn), and bad
inputs are one line."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from helpers.runs import run_copy

from nvsmask3d.data.palette import NONE_COLOUR, class_colours
from nvsmask3d.eval.labelled_export import SH_C0

CACHE = "nvsmask3d_cache"
#: Oracle proposals and reference views only: labelling the demo on CPU takes seconds.
FAST = ["--proposals", "gt", "--top-k", "3", "--n-interp", "0"]


@pytest.fixture
def ground_truth(tiny_demo_root: Path) -> np.ndarray:
    return np.loadtxt(tiny_demo_root / "ground_truth" / "demo.txt", dtype=np.int64)


@pytest.fixture
def double_builds(monkeypatch, ground_truth):
    """``build_encoder`` returns the ground-truth class double (labels exact); records each build."""
    from nvsmask3d.data.proposals import proposals_from_ground_truth
    from nvsmask3d.datasets.registry import get_class_list
    from nvsmask3d.features import clip
    from nvsmask3d.testing.doubles import ClassTextDouble

    classes = get_class_list("replica")
    oracle = proposals_from_ground_truth(ground_truth)
    builds = []

    def build(config=None):
        builds.append(config)
        return ClassTextDouble(classes.eval_names, oracle.gt_labels, classes)

    monkeypatch.setattr(clip, "build_encoder", build)
    return builds


@pytest.fixture
def run_config(tiny_trained_demo, tmp_path: Path) -> Path:
    return run_copy(tiny_trained_demo[1], tmp_path)


def _vertices(path: Path) -> np.ndarray:
    from plyfile import PlyData

    return PlyData.read(str(path))["vertex"].data


def test_export_files_open_in_plyfile_and_open3d_with_the_scene_s_instances_and_classes(
        cli, run_config, tiny_trained_demo, tiny_clip_args, double_builds, ground_truth, tmp_path: Path) -> None:
    import open3d as o3d

    out = tmp_path / "exports"
    r = cli("export", "--load-config", run_config, *FAST, "--output", out, *tiny_clip_args)
    assert r.code == 0, r.text
    instances = np.unique(ground_truth[ground_truth >= 1000])
    labels = np.unique(instances // 1000)
    assert f"demo: {len(instances)} instances of {len(labels)} classes (labels from a labelling now) in {out / 'demo'}" in r.lines
    assert r.lines[-1] == f"Coloured PLYs, legends and splats written to {out}"
    assert sorted(p.name for p in out.rglob("*")) == [".nvsmask3d-owner.json", "demo", "demo_classes.ply",
                                                      "demo_instances.ply", "demo_legend.png", "demo_splat.ply"]
    model = tiny_trained_demo[0]
    xyz = model.means.detach().float().numpy()
    want_instance = np.where(ground_truth >= 1000, ground_truth, -1)
    want_label = np.where(ground_truth >= 1000, ground_truth // 1000, -1)
    from nvsmask3d.datasets.registry import get_class_list

    replica = get_class_list("replica")
    palette = {i: tuple(int(v) for v in c) for i, c in zip(replica.ids, class_colours("replica", replica.ids))}
    for kind in ("instances", "classes"):
        v = _vertices(out / "demo" / f"demo_{kind}.ply")
        assert v.dtype.names == ("x", "y", "z", "red", "green", "blue", "instance", "label", "score")
        assert [v.dtype[n].str for n in v.dtype.names] == ["<f4"] * 3 + ["|u1"] * 3 + ["<i4", "<i4", "<f4"]
        np.testing.assert_array_equal(np.stack([v["x"], v["y"], v["z"]], 1), xyz)
        np.testing.assert_array_equal(v["instance"], want_instance)
        np.testing.assert_array_equal(v["label"], want_label)
        np.testing.assert_array_equal(v["score"], np.where(ground_truth >= 1000, 1.0, 0.0))  # --confidence one
        rgb = np.stack([v["red"], v["green"], v["blue"]], 1)
        assert {tuple(c) for c in rgb[want_instance < 0]} == {NONE_COLOUR}
        colour_of = {}
        for inst in instances:
            (colour,) = {tuple(c) for c in rgb[want_instance == inst]}  # one colour per instance
            colour_of[int(inst)] = colour
        if kind == "instances":
            assert len(set(colour_of.values())) == len(instances)  # every instance its own colour
            assert NONE_COLOUR not in colour_of.values()
        else:
            assert colour_of == {int(i): palette[int(i) // 1000] for i in instances}
        cloud = o3d.io.read_point_cloud(str(out / "demo" / f"demo_{kind}.ply"))
        np.testing.assert_allclose(np.asarray(cloud.points), xyz, atol=0)
        np.testing.assert_array_equal(np.round(np.asarray(cloud.colors) * 255).astype(np.uint8), rgb)

    # The legend: one swatch per class present, in its colour.
    from PIL import Image

    legend = np.asarray(Image.open(out / "demo" / "demo_legend.png").convert("RGB"))
    present = {tuple(c) for c in legend.reshape(-1, 3)}
    assert all(palette[int(i)] in present for i in labels)
    assert legend.shape[0] == 16 + 26 * len(labels)


def test_splat_ply_has_nerfstudio_s_layout_and_the_class_colours(cli, run_config, tiny_trained_demo,
                                                                  tiny_clip_args, double_builds, ground_truth,
                                                                  tmp_path: Path) -> None:
    import open3d as o3d
    from nerfstudio.scripts.exporter import ExportGaussianSplat

    from nvsmask3d.datasets.registry import get_class_list
    from nvsmask3d.eval.labelled_export import splat_properties

    out = tmp_path / "exports"
    assert cli("export", "--load-config", run_config, *FAST, "--output", out, *tiny_clip_args).code == 0
    model = tiny_trained_demo[0]
    v = _vertices(out / "demo" / "demo_splat.ply")
    n_rest = 3 * ((model.config.sh_degree + 1) ** 2 - 1)
    assert v.dtype.names == ("x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2",
                             *(f"f_rest_{i}" for i in range(n_rest)), "opacity", "scale_0", "scale_1", "scale_2",
                             "rot_0", "rot_1", "rot_2", "rot_3")
    assert all(v.dtype[n].str == "<f4" for n in v.dtype.names) and len(v) == model.num_points
    # nerfstudio's own writer, given the model's unrecoloured Gaussians, reads back the same columns.
    ns_file = tmp_path / "ns.ply"
    own = splat_properties(model)
    ExportGaussianSplat.write_ply(str(ns_file), model.num_points, own)
    ns = _vertices(ns_file)
    assert ns.dtype.names == v.dtype.names
    labelled = ground_truth >= 1000
    for name in v.dtype.names:
        if not name.startswith(("f_dc", "f_rest")):
            np.testing.assert_array_equal(v[name], ns[name], err_msg=name)
        else:
            np.testing.assert_array_equal(v[name][~labelled], ns[name][~labelled], err_msg=name)
    np.testing.assert_array_equal(ns["f_dc_0"], model.shs_0[:, 0].detach().numpy())
    # The labelled Gaussians show their class colour whatever the view: DC from the colour, no higher orders.
    replica = get_class_list("replica")
    colours = dict(zip(replica.ids, class_colours("replica", replica.ids)))
    want = np.stack([colours[int(i) // 1000] for i in ground_truth[labelled]]).astype(np.float64)
    dc = np.stack([v[f"f_dc_{i}"] for i in range(3)], 1)[labelled]
    np.testing.assert_allclose((dc * SH_C0 + 0.5) * 255, want, atol=1e-3)
    for i in range(n_rest):
        assert not np.any(v[f"f_rest_{i}"][labelled])
    assert len(o3d.io.read_point_cloud(str(out / "demo" / "demo_splat.ply")).points) == model.num_points


def test_export_reads_the_labels_eval_cached_and_labels_again_when_they_do_not_fit(
        cli, run_config, tiny_clip_args, double_builds, labelling_calls, tmp_path: Path) -> None:
    cache = run_config.parent / CACHE
    r = cli("eval", "--load-config", run_config, *FAST, "--output", tmp_path / "r.json", *tiny_clip_args)
    assert r.code == 0, r.text
    (entry,) = cache.glob("labels_*.json")
    assert labelling_calls == ["demo"] and len(double_builds) == 1
    out = tmp_path / "exports"
    r = cli("export", "--load-config", run_config, *FAST, "--output", out, *tiny_clip_args)
    assert r.code == 0, r.text
    assert any(line.endswith(f"(labels from the label cache) in {out / 'demo'}") for line in r.lines), r.text
    assert labelling_calls == ["demo"] and len(double_builds) == 1  # neither labelling nor CLIP
    first = _vertices(out / "demo" / "demo_classes.ply")

    # Other settings: other labels, made now (and cached beside the first).
    r = cli("export", "--load-config", run_config, *FAST, "--top-k", "2", "--output", out, *tiny_clip_args)
    assert r.code == 0 and labelling_calls == ["demo", "demo"], r.text
    assert len(list(cache.glob("labels_*.json"))) == 2

    # An entry edited to another class list is not the labels asked for: one warning, labelled again.
    data = json.loads(entry.read_text())
    data["class_list"] = {"name": "vocabulary", "names": [f"thing {n}" for n in data["class_list"]["names"]],
                          "ids": [500 + i for i in data["class_list"]["ids"]],
                          "eval_names": [f"thing {n}" for n in data["class_list"]["eval_names"]]}
    data["label_ids"] = [500 + i for i in data["label_ids"]]
    data["label_names"] = [f"thing {n}" for n in data["label_names"]]
    entry.write_text(json.dumps(data))
    r = cli("export", "--load-config", run_config, *FAST, "--output", out, *tiny_clip_args)
    assert r.code == 0 and labelling_calls == ["demo"] * 3, r.text
    assert [line for line in r.lines if "label cache" in line] == [
        f"{entry}: unusable label cache entry (ValueError: labels the vocabulary 'thing basket, thing bed, thing "
        "bench, thing bin, thing bl...', not the replica class list asked now); discarded, labelling again"]
    np.testing.assert_array_equal(_vertices(out / "demo" / "demo_classes.ply"), first)

    # A torn entry: one warning, deleted, labelled again and cached anew.
    entry.write_text(entry.read_text()[:50])
    r = cli("export", "--load-config", run_config, *FAST, "--output", out, *tiny_clip_args)
    assert r.code == 0, r.text
    warnings = [line for line in r.lines if "label cache" in line and "discarded" in line]
    assert len(warnings) == 1 and warnings[0].startswith(f"{entry}: unusable label cache entry (JSONDecodeError: ")
    assert warnings[0].endswith("); discarded, labelling again")
    assert labelling_calls == ["demo"] * 4 and entry.is_file()
    np.testing.assert_array_equal(_vertices(out / "demo" / "demo_classes.ply"), first)
    assert not list(out.glob(".*"))  # no staging folder left


def test_export_labels_with_the_vocabulary_and_then_finds_the_labels_eval_made_of_it(
        cli, run_config, tiny_clip_args, double_builds, labelling_calls, tmp_path: Path) -> None:
    from nvsmask3d.datasets.registry import get_class_list

    words = ["--vocabulary", "chair, table"]
    out = tmp_path / "exports"
    r = cli("export", "--load-config", run_config, *FAST, *words, "--output", out, *tiny_clip_args)
    assert r.code == 0 and labelling_calls == ["demo"], r.text
    assert any(line.endswith(f"(labels from a labelling now) in {out / 'demo'}") for line in r.lines), r.text
    labels = _vertices(out / "demo" / "demo_classes.ply")["label"]
    replica = get_class_list("replica").name_to_id  # the scene has ground truth: the dataset's ids of the names
    assert set(labels[labels >= 0].tolist()) == {replica["chair"], replica["table"]}
    r = cli("eval", "--load-config", run_config, *FAST, *words, "--output", tmp_path / "r.json", *tiny_clip_args)
    assert r.code == 0 and labelling_calls == ["demo", "demo"], r.text
    r = cli("export", "--load-config", run_config, *FAST, *words, "--output", out, *tiny_clip_args)
    assert r.code == 0 and labelling_calls == ["demo", "demo"], r.text  # eval's labels of the same vocabulary
    assert any(line.endswith(f"(labels from the label cache) in {out / 'demo'}") for line in r.lines), r.text
    r = cli("export", "--load-config", run_config, *FAST, "--output", out, *tiny_clip_args)
    assert r.code == 0 and labelling_calls == ["demo"] * 3, r.text  # the dataset's list: other labels


def test_splat_dc_of_a_model_without_sh_is_its_colour_as_sh() -> None:
    """With sh_degree 0 the model keeps logit(RGB); the splat file holds SH DC, (RGB - 0.5) / C0."""
    from types import SimpleNamespace

    import torch

    from nvsmask3d.eval.labelled_export import SH_C0, splat_properties

    rgb = torch.tensor([[0.2, 0.5, 0.9], [1.0, 0.0, 0.25]])
    model = SimpleNamespace(means=torch.zeros(2, 3), shs_0=torch.logit(rgb, eps=1e-10), shs_rest=torch.zeros(2, 0, 3),
                            opacities=torch.zeros(2, 1), scales=torch.zeros(2, 3), quats=torch.tensor([[1.0, 0, 0, 0]] * 2),
                            config=SimpleNamespace(sh_degree=0))
    props = splat_properties(model)
    dc = np.stack([props[f"f_dc_{c}"] for c in range(3)], axis=1)
    np.testing.assert_allclose(dc, ((rgb - 0.5) / SH_C0).numpy(), atol=1e-5)
    assert not [k for k in props if k.startswith("f_rest")]


def test_an_entry_that_does_not_fit_the_scene_is_refused_field_by_field() -> None:
    from nvsmask3d.eval.label_cache import LABEL_CACHE_VERSION, parse_entry

    good = {"version": LABEL_CACHE_VERSION, "scene": "s", "num_points": 10, "num_proposals": 3,
            "class_list": {"name": "c", "names": ["a", "b"], "ids": [1, 2], "eval_names": ["a", "b"]},
            "rows": [0, 2], "label_ids": [1, 2], "label_names": ["a", "b"], "scores": [0.5, 1]}
    parsed = parse_entry(json.dumps(good), 10, 3)
    assert parsed.rows.tolist() == [0, 2] and parsed.label_names == ("a", "b") and parsed.class_list.ids == (1, 2)
    cases = {
        "made for 10 points and 3 proposals, the scene has 11 and 3": ({}, 11),
        "rows must be distinct proposal rows": ({"rows": [0, 3]}, 10),
        "label id 2 is not the class 'a' of the class list": ({"label_names": ["a", "a"]}, 10),
        "scores must be a list of numbers": ({"scores": [0.5, "1"]}, 10),
        "rows, label ids, label names and scores differ in length": ({"scores": [0.5]}, 10),
        "rows must be a list of integers": ({"rows": [0, True]}, 10),
    }
    for message, (change, points) in cases.items():
        with pytest.raises(ValueError) as err:
            parse_entry(json.dumps({**good, **change}), points, 3)
        assert str(err.value) == message


def test_highest_scoring_proposal_owns_a_shared_point() -> None:
    from nvsmask3d.data.labelled_ply import point_instances

    masks = np.array([[1, 1, 0, 0, 0], [0, 1, 1, 0, 0], [0, 0, 1, 1, 0]], dtype=bool)
    assert point_instances(masks, np.array([0.2, 0.9, 0.9])).tolist() == [0, 1, 1, 2, -1]  # a tie: the first
    assert point_instances(masks, np.array([0.95, 0.9, 0.1])).tolist() == [0, 0, 1, 2, -1]
    assert point_instances(np.zeros((0, 3), bool), np.zeros(0)).tolist() == [-1, -1, -1]


def test_palette_is_scannet_s_for_its_classes_and_distinct_otherwise() -> None:
    from nvsmask3d.data.palette import distinct_colours, scannet_colour_map

    # ScanNet's own colours (BenchmarkScripts/ScanNet200/scannet200_constants.py): chair 5, table 7, toilet 33.
    assert class_colours("scannet", [5, 7, 33]).tolist() == [[188, 189, 34], [255, 152, 150], [44, 160, 44]]
    from nvsmask3d.datasets.registry import get_class_list

    # the class list the ScanNet20 profile labels with gets ScanNet's colours too
    assert class_colours(get_class_list("scannet20").name, [5]).tolist() == [[188, 189, 34]]
    assert len(scannet_colour_map("scannet20")) == 39 and len(scannet_colour_map("scannet200")) == 201
    first = distinct_colours(200)
    assert len({tuple(c) for c in first}) == 200 and NONE_COLOUR not in {tuple(c) for c in first}
    np.testing.assert_array_equal(distinct_colours(5), first[:5])  # colour i does not depend on the count
    assert class_colours("replica", [3, 9]).tolist() == first[:2].tolist()


def test_bad_export_inputs_are_one_line(cli, run_config, tiny_clip_args, tmp_path: Path) -> None:
    a_file = tmp_path / "file"
    a_file.write_text("x")
    missing = tmp_path / "none" / "config.yml"
    cases = [
        (["--load-config", run_config, "--output", a_file], f"error: --output {a_file}: is a file; pass a folder"),
        (["--load-config", missing, "--output", tmp_path / "o1"],
         f"error: {missing}: not found (pass the config.yml that ns-train nvsmask3d wrote in the run's folder)"),
        (["--load-config", run_config, run_config, "--output", tmp_path / "o2"],
         f"error: --load-config {run_config}: given twice; pass each scene once"),
        (["--load-config", run_config, "--alpha", "2", "--output", tmp_path / "o3"],
         "error: --alpha must be in (0, 1], got 2.0"),
    ]
    for args, line in cases:
        r = cli("export", *args, *tiny_clip_args)
        assert (r.code, r.lines) == (2, [line])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file", "run"]  # no output folder left behind
    assert not (run_config.parent / CACHE).exists()


def test_export_options_are_the_four_fields() -> None:
    """The command's options: the encoder it keeps between scenes is no option."""
    import dataclasses

    from nvsmask3d.scripts.export_labels import Export

    assert [f.name for f in dataclasses.fields(Export)] == ["load_config", "output", "settings", "clip"]


@pytest.mark.slow
def test_demo_ends_by_exporting_the_run_and_saying_where(cli, tiny_clip_args, tmp_path: Path) -> None:
    out = tmp_path / "outputs"
    r = cli("demo", "--data", tmp_path / "data", "--output-dir", out, "--steps", "2", "--width", "32",
            "--rasterizer", "torch", *tiny_clip_args)
    assert r.code == 0, r.text[-3000:]
    (run,) = out.glob("demo/nvsmask3d/*")
    exports = run / "exports" / "demo"
    assert any(line.startswith("demo: ") and line.endswith(f"(labels from the label cache) in {exports}")
               for line in r.lines), r.text[-3000:]
    # the last word before the next commands: where the report and the coloured PLYs are
    at = r.lines.index("Next:")
    assert r.lines[at - 2:at] == [
        f"Report (AP, AP per class, labels per instance, settings, timings): {run / 'results.json'}",
        f"Coloured PLYs (instances, classes), legend and splat: {exports} (docs/export.md says how to open them)"]
    report = json.loads((run / "results.json").read_text())  # eval's layout
    assert set(report) >= {"headline", "results", "scenes", "config"} and len(report["scenes"]["demo"]["instances"]) > 0
    assert sorted(p.name for p in exports.iterdir()) == [".nvsmask3d-owner.json", "demo_classes.ply",
                                                          "demo_instances.ply", "demo_legend.png", "demo_splat.ply"]
