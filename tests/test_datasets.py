"""Data sets that detector frameworks load as they are: COCO through pycocotools, the
Ultralytics YOLO layout, and detection scored with COCOeval."""

import contextlib
import io
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from pycocotools.coco import COCO

from analysis.coco_eval import coco_scores
from scenarios import load_scenario
from tests.conftest import oemtwin
from twin.dataset import in_validation, png8, visible_region

SEEDS = ("--first-seed", "7100", "--frames", "2")
RADIUS_UM = load_scenario("paper-on-device").oems.outer_diameter_um / 2


@pytest.fixture(scope="module")
def datasets(tmp_path_factory):
    """The same two frames as COCO + 16-bit TIFF, YOLO segments + PNG, YOLO pose + PNG."""
    root = tmp_path_factory.mktemp("datasets")
    made = {}
    for name, extra in (("coco", ()), ("yolo", ("--labels", "yolo", "--val-share", "0.5")),
                        ("pose", ("--labels", "yolo-pose", "--val-share", "0.5"))):
        made[name] = root / name
        result = oemtwin("dataset", "paper-on-device", *SEEDS, *extra, "--out", str(made[name]))
        assert result.returncode == 0, result.stderr
    return made


def _coco(path):
    with contextlib.redirect_stdout(io.StringIO()):
        return COCO(str(path))


def _frame(directory, entry):
    return cv2.imread(str(directory / entry["file_name"]), cv2.IMREAD_UNCHANGED)


def test_pycocotools_makes_a_mask_of_every_annotation_and_boxes_bound_them(datasets):
    coco = _coco(datasets["coco"] / "annotations.json")
    annotations = coco.loadAnns(coco.getAnnIds())
    assert {a["category_id"] for a in annotations} == {1, 2, 3}
    radius_px = {image["id"]: RADIUS_UM / image["pixel_size_um"] for image in coco.dataset["images"]}
    for a in annotations:
        mask = coco.annToMask(a)
        rows, cols = np.nonzero(mask)
        assert len(rows) > 0 and a["iscrowd"] == 0
        x, y, w, h = a["bbox"]
        assert cols.min() >= np.floor(x) and cols.max() < np.ceil(x + w)
        assert rows.min() >= np.floor(y) and rows.max() < np.ceil(y + h)
        assert a["area"] == pytest.approx(mask.sum(), rel=0.03, abs=5)  # raster of small debris
        if a["category_id"] == 1:
            assert mask[round(a["y_px"]), round(a["x_px"])] == 1  # covers its true centre
            # the cogwheel: about the disc of its outer radius, teeth cut in
            assert 0.8 < a["area"] / (np.pi * radius_px[a["image_id"]] ** 2) < 1.0
            assert a["num_keypoints"] == 2 and len(a["keypoints"]) == 6
            cx, cy, _, ax, ay, _ = a["keypoints"]
            assert np.hypot(ax - cx, ay - cy) == pytest.approx(radius_px[a["image_id"]], rel=0.05)
            assert np.arctan2(ay - cy, ax - cx) == pytest.approx(a["theta_rad"], abs=0.02)
    oem = coco.loadCats(1)[0]
    assert oem["keypoints"] == ["centre", "aperture"] and oem["skeleton"] == [[1, 2]]
    info = coco.dataset
    assert info["licenses"] and all(image["license"] == 1 for image in info["images"])
    assert all((datasets["coco"] / image["file_name"]).is_file() for image in info["images"])


def _dark_outside(frame, mask, x_px, y_px, radius_px, taken):
    """The share of the OEM's dark pixels (within 1.3 radii, not of another object) that
    lie outside the mask dilated by 3 px."""
    # Only a square about the OEM counts: its 1.3 radii, and the 3 px that the dilation reads
    # around them.
    reach = int(np.ceil(1.3 * radius_px)) + 4
    top, left = max(int(y_px) - reach, 0), max(int(x_px) - reach, 0)
    window = np.s_[top:int(y_px) + reach + 1, left:int(x_px) + reach + 1]
    frame, mask, taken = frame[window], np.ascontiguousarray(mask[window]), taken[window]
    rows, cols = np.mgrid[top:top + frame.shape[0], left:left + frame.shape[1]]
    near = np.hypot(cols - x_px, rows - y_px) < 1.3 * radius_px
    background = np.median(frame[near & (mask == 0) & ~taken])
    dark = near & ~taken & (frame < 0.8 * background)
    grown = cv2.dilate(mask, np.ones((7, 7), np.uint8)) > 0
    return (dark & ~grown).sum() / max(dark.sum(), 1)


def test_each_oem_mask_agrees_with_the_rendered_frame(datasets):
    """The OEM's dark rim lies inside its mask's dilation; the same mask shifted by 15 px
    does not (so the check can fail)."""
    directory = datasets["coco"]
    coco = _coco(directory / "annotations.json")
    for entry in coco.dataset["images"]:
        frame = _frame(directory, entry).astype(float)
        radius_px = RADIUS_UM / entry["pixel_size_um"]
        annotations = coco.loadAnns(coco.getAnnIds(imgIds=[entry["id"]]))
        masks = {a["id"]: coco.annToMask(a) for a in annotations}
        covering = sum(mask.astype(np.int32) for mask in masks.values())  # objects a pixel
        for a in (a for a in annotations if a["category_id"] == 1):
            mask = masks[a["id"]]
            others = covering - mask > 0
            args = (a["x_px"], a["y_px"], radius_px, others)
            assert _dark_outside(frame, mask, *args) < 0.01, (entry["seed"], a["oem_id"])
            shifted = np.roll(mask, 15, axis=1)
            assert _dark_outside(frame, shifted, *args) > 0.1


def test_visible_region_clips_to_the_frame():
    half_out = [[-50.5, 10.0], [49.5, 10.0], [49.5, 30.0], [-50.5, 30.0]]  # pixel centres
    region = visible_region(half_out, 640, 480)
    assert region is not None and region.area_px2 == pytest.approx(50 * 20)
    assert region.bbox == [0.0, 10.5, 50.0, 20.0]  # COCO corners: +0.5
    points = np.reshape(region.polygons[0], (-1, 2))
    assert points.min() >= 0 and points[:, 0].max() <= 640
    assert visible_region([[700, 10], [720, 10], [720, 30]], 640, 480) is None


def test_png8_is_the_documented_fixed_mapping_of_the_camera_frame(datasets):
    coco16 = json.loads((datasets["coco"] / "annotations.json").read_text())
    coco8 = json.loads((datasets["yolo"] / "annotations.json").read_text())
    bit_depth = load_scenario("paper-on-device").optics.bit_depth
    assert "255" in coco8["info"]["intensity_mapping"]
    for a, b in zip(coco16["images"], coco8["images"], strict=True):
        assert a["seed"] == b["seed"]
        wide, narrow = _frame(datasets["coco"], a), _frame(datasets["yolo"], b)
        assert wide.dtype == np.uint16 and narrow.dtype == np.uint8
        np.testing.assert_array_equal(narrow, png8(wide, bit_depth))
        expected = np.rint(wide.astype(float) * 255 / (2**bit_depth - 1))
        np.testing.assert_array_equal(narrow, expected.astype(np.uint8))


def _yolo_rows(directory):
    """Each image of the layout with its label rows, found as Ultralytics finds them (the
    last /images/ of the path replaced by /labels/, the suffix by .txt)."""
    data = yaml.safe_load((directory / "data.yaml").read_text())
    root = directory.resolve()
    assert data["path"] == str(root)
    names = data["names"]
    assert sorted(names) == list(range(len(names)))  # contiguous class indices from 0
    found = {}
    for split in ("train", "val"):
        images = sorted((root / data[split]).iterdir())
        assert images and all(p.suffix == ".png" for p in images)
        for image in images:
            # Ultralytics' img2label_paths
            label = Path("/labels/".join(str(image).rsplit("/images/", 1)).rsplit(".", 1)[0]
                         + ".txt")
            assert label == root / "labels" / split / f"{image.stem}.txt" and label.is_file()
            rows = [line.split() for line in label.read_text().splitlines()]
            found[(split, image.stem)] = rows
            for row in rows:
                assert int(row[0]) in names and row[0] == str(int(row[0]))
                numbers = row[1:]
                if "kpt_shape" in data:  # a box, then x y visibility of each keypoint
                    assert all(v in ("0", "1", "2") for v in numbers[6::3])
                    numbers = numbers[:4] + [v for k, v in enumerate(numbers[4:]) if k % 3 < 2]
                assert all(0.0 <= float(v) <= 1.0 for v in numbers)
    return data, found


def test_yolo_segment_layout_follows_the_published_format(datasets):
    data, found = _yolo_rows(datasets["yolo"])
    assert data["names"] == {0: "oem", 1: "debris", 2: "cell"}
    coco = json.loads((datasets["yolo"] / "annotations.json").read_text())
    for image in coco["images"]:  # the split by seed, each frame in exactly one
        split = "val" if in_validation(image["id"], 0.5) else "train"
        assert image["split"] == split and image["file_name"].startswith(f"images/{split}/")
        rows = found[(split, image["file_name"].split("/")[-1][:-4])]
        labelled = [a for a in coco["annotations"] if a["image_id"] == image["id"]]
        assert sorted(int(r[0]) for r in rows) == sorted(a["category_id"] - 1 for a in labelled)
        for row in rows:  # class, then x y pairs of a polygon of at least three points
            assert len(row) % 2 == 1 and len(row) >= 7
        oem_rows = [np.reshape(np.array(r[1:], float), (-1, 2)) for r in rows if r[0] == "0"]
        size = np.array([image["width"], image["height"]])
        for a in (a for a in labelled if a["category_id"] == 1):  # the OEM's own outline
            centre = np.array([a["x_px"] + 0.5, a["y_px"] + 0.5]) / size
            assert min(np.abs(p.mean(axis=0) - centre).max() for p in oem_rows) < 0.002


def test_yolo_pose_layout_has_boxes_and_centre_aperture_keypoints(datasets):
    data, found = _yolo_rows(datasets["pose"])
    assert data["names"] == {0: "oem"} and data["kpt_shape"] == [2, 3]
    assert data["flip_idx"] == [0, 1]
    coco = json.loads((datasets["pose"] / "annotations.json").read_text())
    for image in coco["images"]:
        rows = found[(image["split"], image["file_name"].split("/")[-1][:-4])]
        oems = [a for a in coco["annotations"]
                if a["image_id"] == image["id"] and a["category_id"] == 1]
        assert len(rows) == len(oems) == 6
        size = np.array([image["width"], image["height"]] * 2)
        for row, a in zip(rows, oems, strict=True):
            assert len(row) == 1 + 4 + 2 * 3 and row[0] == "0"
            x, y, w, h = a["bbox"]
            box = np.array([x + w / 2, y + h / 2, w, h]) / size
            np.testing.assert_allclose(np.array(row[1:5], float), box, atol=1e-6)
            kx, ky, kv, qx, qy, qv = a["keypoints"]
            np.testing.assert_allclose(np.array([row[5], row[6], row[8], row[9]], float),
                                       np.array([kx, ky, qx, qy]) / size, atol=1e-6)
            assert row[7] == str(kv) == "2" and row[10] == str(qv)


def test_detect_over_a_data_set_reports_coco_ap_and_a_worse_detector_scores_less(datasets):
    directory = datasets["coco"]
    result = oemtwin("detect", str(directory), "--scenario", "paper-on-device")
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    assert "[2/2]" in result.stderr and report["frames"] == 2
    assert report["coco"]["bbox"]["AP50"] >= 95 and report["coco"]["keypoints"]["AP50"] >= 95
    assert report["oemtwin"]["recall"] >= 98 and report["oemtwin"]["precision"] >= 98
    dataset = json.loads((directory / "annotations.json").read_text())
    results = json.loads((directory / "detections.json").read_text())
    assert report["coco"] == coco_scores(dataset, results)
    assert {r["category_id"] for r in results} == {1}
    assert all(0 <= r["score"] <= 1 and len(r["bbox"]) == 4 for r in results)
    # the same detections facing backwards: boxes unchanged, keypoints fail
    backwards = [r | {"keypoints": [r["keypoints"][0], r["keypoints"][1], 2,
                                    2 * r["keypoints"][0] - r["keypoints"][3],
                                    2 * r["keypoints"][1] - r["keypoints"][4], 2]}
                 for r in results]
    scores = coco_scores(dataset, backwards)
    assert scores["bbox"] == report["coco"]["bbox"] and scores["keypoints"]["AP"] < 20
    # every other detection dropped: recall halves
    assert coco_scores(dataset, results[::2])["bbox"]["AR"] == pytest.approx(50, abs=1)
    assert coco_scores(dataset, [])["bbox"]["AP"] == 0


def test_bad_data_sets_and_options_get_one_line_and_nothing_is_written(tmp_path, datasets):
    empty = tmp_path / "empty"
    empty.mkdir()
    broken = tmp_path / "broken"
    broken.mkdir()
    annotations = json.loads((datasets["coco"] / "annotations.json").read_text())
    (broken / "annotations.json").write_text(json.dumps(annotations))
    (broken / "images").mkdir()
    (broken / "images" / "frame_00000.tif").write_bytes(b"not a tiff")
    for args, says in (
            (("detect", str(empty), "--scenario", "paper-on-device"), "without annotations.json"),
            (("detect", str(broken), "--scenario", "paper-on-device"), "frame_00000.tif"),
            (("dataset", "paper-on-device", "--frames", "1", "--val-share", "1.5", "--out",
              str(tmp_path / "x")), "--val-share"),
            (("dataset", "paper-on-device", "--frames", "1", "--labels", "voc", "--out",
              str(tmp_path / "y")), "--labels")):
        result = oemtwin(*args)
        assert result.returncode == 2, result.stderr
        assert len(result.stderr.strip().splitlines()) == 1 and says in result.stderr
        assert "Traceback" not in result.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["broken", "empty"]
    assert not (broken / "detections.json").exists() and not any(empty.iterdir())


def test_the_same_seeds_give_the_same_bytes_in_any_process(tmp_path, datasets):
    import os
    import subprocess
    import sys

    out = tmp_path / "again"
    env = os.environ | {"PYTHONHASHSEED": "12345"}
    subprocess.run([sys.executable, "-m", "twin.cli", "dataset", "paper-on-device", *SEEDS,
                    "--labels", "yolo", "--val-share", "0.5", "--out", str(out)],
                   env=env, check=True, capture_output=True)
    first = datasets["yolo"]
    names = sorted(str(p.relative_to(first)) for p in first.rglob("*") if p.is_file())
    assert names == sorted(str(p.relative_to(out)) for p in out.rglob("*") if p.is_file())
    for name in names:
        if name != "data.yaml":  # names its own absolute root
            assert (first / name).read_bytes() == (out / name).read_bytes(), name


def test_an_oem_cut_by_the_frame_is_labelled_with_its_visible_part(tmp_path):
    """The corridor's second OEM sits 43 px beyond the frame's right edge, its rim inside."""
    from tests.test_drawn_device import write_scenario

    out = tmp_path / "cut"
    result = oemtwin("dataset", str(write_scenario(tmp_path)), "--frames", "1", "--out", str(out))
    assert result.returncode == 0, result.stderr
    coco = _coco(out / "annotations.json")
    width = coco.dataset["images"][0]["width"]
    oems = coco.loadAnns(coco.getAnnIds(catIds=[1]))
    assert sorted(a["centre_in_frame"] for a in oems) == [False, True]
    whole, cut = sorted(oems, key=lambda a: a["centre_in_frame"], reverse=True)
    assert cut["x_px"] > width and cut["keypoints"][:3] == [0, 0, 0] and cut["num_keypoints"] <= 1
    assert 0 < cut["area"] < 0.3 * whole["area"]
    x, _, w, _ = cut["bbox"]
    assert x >= width - 60 and x + w == pytest.approx(width)
    mask = coco.annToMask(cut)
    assert mask.sum() == pytest.approx(cut["area"], rel=0.05) and mask[:, : width - 60].sum() == 0
