"""The feature and label caches are checked against what they should hold, through the real commands on the demo
scene: an entry with NaN features, features of another width, proposal or camera ids out of range, labels of
another vocabulary or other settings, or a label edited by hand is one warning line, recomputed and rewritten, and
the result is the one a run without the entry gives; the user's files are untouched."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from types import SimpleNamespace
from typing import Callable, Dict

import pytest
import torch
from helpers.file_checksums import checksums

from nvsmask3d.data.ownership import MARKER

CACHE = "nvsmask3d_cache"
#: Two reference views and one interpolated view per proposal: the cases reach both kinds of camera id.
OPTIONS = ["--top-k", "2"]
WORDS = ["--vocabulary", "chair, table"]


def _run(*args: str) -> None:
    """The command as the console script runs it (module fixtures have no ``cli``); a failure fails the test."""
    import tyro

    from nvsmask3d.scripts.cli import Commands, run

    run(tyro.cli(Commands, args=[str(a) for a in args]))


@pytest.fixture(scope="module")
def evaluated(tiny_trained_demo, tiny_clip_args, tmp_path_factory) -> SimpleNamespace:
    """A run evaluated three times (the dataset's list, a vocabulary, cosine confidence: one feature entry, three
    label entries) and exported from a labelling made then (no label entry): the uncached results."""
    root = tmp_path_factory.mktemp("evaluated")
    config = root / "run" / "config.yml"
    config.parent.mkdir()
    config.write_text(tiny_trained_demo[1].read_text())
    cache = config.parent / CACHE
    labels: Dict[str, str] = {}
    for name, extra in (("dataset", []), ("vocabulary", WORDS), ("cosine", ["--confidence", "cosine"])):
        before = set(cache.glob("labels_*.json"))
        _run("eval", "--load-config", config, *OPTIONS, *extra, "--output", root / f"{name}.json", *tiny_clip_args)
        (labels[name],) = {p.name for p in set(cache.glob("labels_*.json")) - before}
    (features,) = cache.glob("features_*.pt")
    reference = root / "reference"
    shutil.copytree(config.parent, reference / "run")
    (reference / "run" / CACHE / labels["dataset"]).unlink()
    _run("export", "--load-config", reference / "run" / "config.yml", *OPTIONS, "--output", reference / "exports",
         *tiny_clip_args)
    return SimpleNamespace(config=config, report=root / "dataset.json", features=features.name, labels=labels,
                           exports=reference / "exports" / "demo")


@pytest.fixture
def run_with_caches(evaluated, tmp_path: Path) -> Path:
    """A copy of the evaluated run with its caches (what a user who copies a run folder has): its config.yml."""
    shutil.copytree(evaluated.config.parent, tmp_path / "run")
    return tmp_path / "run" / "config.yml"


def _user_files(tiny_demo_root: Path, tiny_trained_demo, config: Path) -> Dict[str, str]:
    """The dataset scene, the trained run and the run copy's config.yml (its cache is nvsmask3d's to rewrite)."""
    return checksums(tiny_demo_root, tiny_trained_demo[1].parent, config)


def _scene_report(path: Path) -> dict:
    """results.json without the timings and whether the features came from the cache."""
    report = json.loads(path.read_text())
    report.pop("total_time_s")
    report.pop("labels_csv")  # beside each report, named after it
    report["config"].pop("scenes")  # the run copy's path
    for scene in report["scenes"].values():
        scene.pop("timings_s")
        scene.pop("cached_features")
    return report


def _no_traceback(result) -> None:
    assert not any("Traceback" in line for line in result.lines), result.text


# ----------------------------------------------------------------------------------------- the feature cache


def _nan(entry: Dict[str, torch.Tensor], report: dict, cameras: int) -> str:
    entry["features"][5, 3] = float("nan")
    return f"1 of {entry['features'].shape[0]} features hold NaN or infinity"


def _narrow(entry: Dict[str, torch.Tensor], report: dict, cameras: int) -> str:
    entry["features"] = entry["features"][:, :16].contiguous()
    return "features are 16-d, this CLIP's are 32-d"


def _proposal_id(entry: Dict[str, torch.Tensor], report: dict, cameras: int) -> str:
    proposals = report["scenes"]["demo"]["proposals"]
    entry["instance"][-1] = proposals
    return f"proposal ids {int(entry['instance'].min())}..{proposals}, the scene has {proposals} proposals"


def _reference_camera(entry: Dict[str, torch.Tensor], report: dict, cameras: int) -> str:
    reference = torch.nonzero(~entry["is_interpolated"]).flatten()
    entry["camera"][reference[0]] = cameras
    ids = entry["camera"][reference]
    return f"reference camera ids {int(ids.min())}..{cameras}, these settings have {cameras}"


def _interpolated_camera(entry: Dict[str, torch.Tensor], report: dict, cameras: int) -> str:
    interpolated = torch.nonzero(entry["is_interpolated"]).flatten()
    entry["camera"][interpolated[0]] = -1
    ids = entry["camera"][interpolated]
    # top-k 2, N_interp 1: at most one interpolated pose per proposal
    return f"interpolated camera ids -1..{int(ids.max())}, these settings have {report['scenes']['demo']['proposals']}"


@pytest.mark.parametrize("tamper", [_nan, _narrow, _proposal_id, _reference_camera, _interpolated_camera],
                         ids=["nan", "wrong-dimension", "proposal-id", "reference-camera-id", "interpolated-camera-id"])
def test_a_feature_entry_that_does_not_fit_is_one_line_recomputed_and_rewritten(
        cli, evaluated, run_with_caches, tiny_demo_root, tiny_trained_demo, tiny_clip_args, tmp_path: Path,
        tamper: Callable) -> None:
    entry = run_with_caches.parent / CACHE / evaluated.features
    written = torch.load(entry, weights_only=True)
    tampered = {k: v.clone() for k, v in written.items()}
    cameras = len(list((tiny_demo_root / "demo" / "color").glob("*.jpg")))  # every frame is a training camera
    problem = tamper(tampered, json.loads(evaluated.report.read_text()), cameras)
    torch.save(tampered, entry)
    before = _user_files(tiny_demo_root, tiny_trained_demo, run_with_caches)

    out = tmp_path / "results.json"
    r = cli("eval", "--load-config", run_with_caches, *OPTIONS, "--output", out, *tiny_clip_args)
    assert r.code == 0, r.text
    _no_traceback(r)
    assert [line for line in r.lines if "feature cache" in line] == [
        f"{entry}: feature cache entry does not fit this scene and these settings ({problem}); discarded, "
        "recomputing"]
    assert not any("no usable view" in line for line in r.lines), r.text
    report = json.loads(out.read_text())
    assert report["scenes"]["demo"]["cached_features"] is False
    assert _scene_report(out) == _scene_report(evaluated.report)  # the labels and AP of the run without a cache
    rewritten = torch.load(entry, weights_only=True)
    assert all(torch.equal(rewritten[k], written[k]) for k in written)
    assert _user_files(tiny_demo_root, tiny_trained_demo, run_with_caches) == before


# ------------------------------------------------------------------------------------------- the label cache


def _export_files(folder: Path) -> Dict[str, str]:
    """The checksums of an export folder's files by name, without its owner marker."""
    return {Path(k).name: v for k, v in checksums(folder).items() if Path(k).name != MARKER}


def _export(cli, config: Path, out: Path, tiny_clip_args) -> SimpleNamespace:
    r = cli("export", "--load-config", config, *OPTIONS, "--output", out, *tiny_clip_args)
    assert r.code == 0, r.text
    _no_traceback(r)
    return r


def _label_case(cli, evaluated, config: Path, tiny_demo_root, tiny_trained_demo, tiny_clip_args, tmp_path: Path,
                entry: Path, reason: str) -> None:
    """Export the run whose label entry was tampered with: one warning, labelled again (from the cached
    features), the export of the run without the entry, the entry rewritten, the user's files untouched."""
    before = _user_files(tiny_demo_root, tiny_trained_demo, config)
    out = tmp_path / "exports"
    r = _export(cli, config, out, tiny_clip_args)
    assert [line for line in r.lines if "cache entry" in line or "from the cache (" in line] == [
        f"{entry}: unusable label cache entry (ValueError: {reason}); discarded, labelling again",
        "demo: prompt features from the cache (" + evaluated.features + ")"]
    assert any(line.endswith(f"(labels from a labelling now) in {out / 'demo'}") for line in r.lines), r.text
    # the same export, byte for byte; only the owner marker (which names this process and time) differs
    assert (out / "demo" / MARKER).is_file()
    assert _export_files(out / "demo") == _export_files(evaluated.exports)
    assert entry.read_bytes() == (evaluated.config.parent / CACHE / evaluated.labels["dataset"]).read_bytes()
    assert _user_files(tiny_demo_root, tiny_trained_demo, config) == before
    r = _export(cli, config, tmp_path / "again", tiny_clip_args)  # the rewritten entry serves the next export
    assert any(line.endswith("(labels from the label cache) in " + str(tmp_path / "again" / "demo"))
               for line in r.lines), r.text


def test_a_label_entry_copied_from_another_vocabulary_is_a_miss(cli, evaluated, run_with_caches, tiny_demo_root,
                                                                 tiny_trained_demo, tiny_clip_args,
                                                                 tmp_path: Path) -> None:
    cache = run_with_caches.parent / CACHE
    entry = cache / evaluated.labels["dataset"]
    shutil.copyfile(cache / evaluated.labels["vocabulary"], entry)
    _label_case(cli, evaluated, run_with_caches, tiny_demo_root, tiny_trained_demo, tiny_clip_args, tmp_path, entry,
                "labels the vocabulary 'chair, table', not the replica class list asked now")


def test_a_label_entry_copied_from_other_settings_is_a_miss(cli, evaluated, run_with_caches, tiny_demo_root,
                                                             tiny_trained_demo, tiny_clip_args,
                                                             tmp_path: Path) -> None:
    cache = run_with_caches.parent / CACHE
    entry = cache / evaluated.labels["dataset"]
    shutil.copyfile(cache / evaluated.labels["cosine"], entry)
    cosine = evaluated.labels["cosine"][len("labels_"):-len(".json")]
    dataset = evaluated.labels["dataset"][len("labels_"):-len(".json")]
    _label_case(cli, evaluated, run_with_caches, tiny_demo_root, tiny_trained_demo, tiny_clip_args, tmp_path, entry,
                f"written for the settings of key {cosine!r}, not these ({dataset})")


def _edited(entry: Path, edit: Callable[[dict], None]) -> None:
    data = json.loads(entry.read_text())
    edit(data)
    entry.write_text(json.dumps(data, indent=1))


def test_a_label_id_edited_to_another_class_is_a_miss(cli, evaluated, run_with_caches, tiny_demo_root,
                                                       tiny_trained_demo, tiny_clip_args, tmp_path: Path) -> None:
    entry = run_with_caches.parent / CACHE / evaluated.labels["dataset"]

    def another_class(data: dict) -> None:  # a consistent edit: the id and its name, both of the class list
        names = data["class_list"]["names"]
        other = next(i for i, n in zip(data["class_list"]["ids"], names) if n != data["label_names"][0])
        data["label_ids"][0] = other
        data["label_names"][0] = dict(zip(data["class_list"]["ids"], names))[other]

    _edited(entry, another_class)
    _label_case(cli, evaluated, run_with_caches, tiny_demo_root, tiny_trained_demo, tiny_clip_args, tmp_path, entry,
                "its content differs from what was written (edited since)")


def test_a_label_id_outside_the_class_list_is_a_miss(cli, evaluated, run_with_caches, tiny_demo_root,
                                                      tiny_trained_demo, tiny_clip_args, tmp_path: Path) -> None:
    entry = run_with_caches.parent / CACHE / evaluated.labels["dataset"]
    name = json.loads(entry.read_text())["label_names"][0]

    def outside(data: dict) -> None:
        data["label_ids"][0] = 999

    _edited(entry, outside)
    _label_case(cli, evaluated, run_with_caches, tiny_demo_root, tiny_trained_demo, tiny_clip_args, tmp_path, entry,
                f"label id 999 is not the class {name!r} of the class list")
