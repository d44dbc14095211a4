"""The texture bank from folders of photos: tiles, atlas (linear light, mip levels), the split by
source image, and blur-imu-synth rendering with photo textures."""

from __future__ import annotations

import bz2
import io
import itertools
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import skimage.data
import yaml
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from blur_imu_ros.decoding import decode_image
from blur_imu_ros.synth import photo_sources, textures
from blur_imu_ros.synth.cli import main as synth_main
from blur_imu_ros.synth.oracle import rerender
from blur_imu_ros.synth.photo_bank import SPLITS, bank_tiles, find_photos, manifest, seamless, select
from blur_imu_ros.synth.textures import LEVELS, TILE, TextureConfig, srgb_to_linear, texture_atlas
from blur_imu_ros.training import validate
from blur_imu_ros.training.linear_blur import LinearBlurSource


def _write(path: Path, rgb: np.ndarray) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), np.ascontiguousarray(rgb[..., ::-1] if rgb.ndim == 3 else rgb))
    return path


@pytest.fixture(scope="module")
def photos(tmp_path_factory) -> Path:
    """A few photos in two sub-folders: colour and grey, JPEG and PNG, one larger than a tile, one smaller."""
    root = tmp_path_factory.mktemp("photos")
    _write(root / "cam" / "astronaut.jpg", skimage.data.astronaut())
    _write(root / "cam" / "coffee.png", skimage.data.coffee())
    _write(root / "cam" / "camera.png", skimage.data.camera())  # grey
    _write(root / "phone" / "gravel.jpg", skimage.data.gravel())
    _write(root / "phone" / "small.png", skimage.data.chelsea()[:120, :160])
    return root


def test_bank_tiles_are_periodic_srgb_crops_of_every_photo(photos):
    bank = bank_tiles([photos], "all", tiles_per_photo=3, size=TILE)
    assert len(bank.photos) == 5 and len(bank.tiles) == 15
    assert sorted(np.unique(bank.owner)) == list(range(5))
    assert {p.source for p in bank.photos} == {"cam", "phone"}
    for tile in bank.tiles:
        assert tile.shape == (TILE, TILE, 3) and tile.dtype == np.float32
        assert tile.min() >= 0.0 and tile.max() <= 1.0 and tile.std() > 0.01
    again = bank_tiles([photos], "all", tiles_per_photo=3, size=TILE)
    assert all(np.array_equal(a, b) for a, b in zip(bank.tiles, again.tiles, strict=True))  # deterministic


def test_seamless_tiles_continue_across_the_wrap():
    block = np.random.default_rng(1).random((40, 40, 3)).astype(np.float32)
    tile = seamless(block, 8)
    assert tile.shape == (32, 32, 3)
    np.testing.assert_array_equal(tile[8:, 8:], block[8:32, 8:32])  # away from the band: the crop itself
    # first row and column: the pixels just beyond the last ones, so the wrapped tile runs on without a seam
    np.testing.assert_allclose(tile[0, 8:], block[32, 8:32], atol=1e-7)
    np.testing.assert_allclose(tile[8:, 0], block[8:32, 32], atol=1e-7)
    # then a linear fade to the crop's own pixels: two rows in, a quarter own and three quarters beyond
    np.testing.assert_allclose(tile[2, 8:], 0.25 * block[2, 8:32] + 0.75 * block[34, 8:32], atol=1e-6)


def test_atlas_from_photos_is_linear_and_mip_mapped_with_the_procedural_share(photos):
    cfg = TextureConfig(procedural=4, photo_dirs=(str(photos),), split="all", procedural_share=0.25, tiles_per_photo=2)
    atlas = texture_atlas(cfg)
    assert atlas.image.dtype == np.float32 and atlas.image.min() >= 0.0 and atlas.image.max() <= 1.0
    bank = bank_tiles([photos], "all", tiles_per_photo=2, size=TILE)
    packed = 4 + len(bank.tiles)
    assert set(np.unique(atlas.physical)) == set(range(packed))
    assert np.mean(atlas.physical < 4) == pytest.approx(0.25, abs=0.01)
    k = int(np.flatnonzero(atlas.physical == 4 + 3)[0])  # a texture id showing photo tile 3
    levels = []
    for lev in range(LEVELS):
        x, y = atlas.origin[k, lev].astype(int)
        s = TILE >> lev
        levels.append(atlas.image[y : y + s, x : x + s])
    np.testing.assert_allclose(levels[0], srgb_to_linear(bank.tiles[3]), atol=1e-6)  # linearised sRGB
    for fine, coarse in itertools.pairwise(levels):
        s = coarse.shape[0]
        np.testing.assert_allclose(coarse, cv2.resize(fine, (s, s), interpolation=cv2.INTER_AREA), atol=1e-5)
    assert levels[-1].shape == (1, 1, 3)


def test_split_by_source_image_holds_and_is_recorded(tmp_path):
    rng = np.random.default_rng(3)
    for i in range(40):
        _write(tmp_path / "a" / f"p{i:02d}.png", rng.integers(0, 256, (12, 16, 3), dtype=np.uint8))
    (tmp_path / "b").mkdir()
    shutil.copy(tmp_path / "a" / "p07.png", tmp_path / "b" / "copy_of_p07.png")
    renamed = tmp_path / "c"
    renamed.mkdir()
    for p in sorted((tmp_path / "a").iterdir())[:10]:
        shutil.copy(p, renamed / f"renamed_{p.name}")
    found = find_photos([tmp_path / "a", tmp_path / "b"])
    assert len(found) == 40  # the identical copy counts once
    record = manifest(found, tmp_path)
    by_hash: dict[str, set[str]] = {}
    for entry in record["photos"]:
        by_hash.setdefault(entry["sha256"], set()).add(entry["split"])
    assert all(len(s) == 1 for s in by_hash.values())  # no source image in two splits
    assert sum(sum(c.values()) for c in record["counts"].values()) == 40
    assert all(record["counts"]["a"][s] > 0 for s in SPLITS)
    parts = {s: {p.sha256 for p in select(found, s)} for s in SPLITS}
    assert not parts["train"] & parts["validation"] and not parts["train"] & parts["development"]
    assert not parts["validation"] & parts["development"]
    # by content: the same photo under another name and folder falls in the same split
    split_of_hash = {p.sha256: p.split for p in found}
    assert all(split_of_hash[p.sha256] == p.split for p in find_photos([renamed]))
    # what the renderer gets for a split are tiles of that split's photos only
    validation = bank_tiles([tmp_path / "a"], "validation", tiles_per_photo=1, size=32)
    assert {p.split for p in validation.photos} == {"validation"}
    assert len(validation.tiles) == len(parts["validation"])


def _bag_images(bag: Path) -> list[np.ndarray]:
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        conns = [c for c in reader.connections if c.topic == "/camera/image_raw"]
        return [decode_image(reader.deserialize(raw, c.msgtype)) for c, _, raw in reader.messages(connections=conns)]


def test_synth_sequence_renders_with_the_photos_of_a_texture_dir(tmp_path, photos, capsys):
    red = tmp_path / "red"
    for name in ("astronaut", "coffee", "chelsea"):
        img = getattr(skimage.data, name)().copy()
        img[..., 1:] = 0  # photos with no green or blue: surfaces textured with them render red
        _write(red / f"{name}.png", img)
    common = [
        "sequence",
        "--frames",
        "2",
        "--size",
        "64x48",
        "--seed",
        "5",
        "--preset",
        "rotation",
        "--exposure",
        "0.012",
    ]
    assert (
        synth_main(
            [
                *common,
                "--out",
                str(tmp_path / "photo"),
                "--texture-dir",
                str(red),
                "--texture-split",
                "all",
                "--procedural-share",
                "0",
            ]
        )
        == 0
    )
    assert synth_main([*common, "--out", str(tmp_path / "procedural")]) == 0
    photo, procedural = _bag_images(tmp_path / "photo"), _bag_images(tmp_path / "procedural")

    def red_ratio(img: np.ndarray) -> float:
        means = img.reshape(-1, 3).astype(float).mean(0)
        return means[0] / max(means[1], means[2], 1.0)

    assert all(red_ratio(img) > 3.0 for img in photo)
    assert all(red_ratio(img) < 2.0 for img in procedural)
    info = yaml.safe_load((tmp_path / "photo" / "sequence.yaml").read_text())
    assert info["textures"]["photo_dirs"] == [str(red.resolve())]
    seq, _ = rerender(tmp_path / "photo")  # the oracle renders the recording again with the same photos
    np.testing.assert_array_equal(seq.frames[0].sample.image, photo[0])


def test_missing_or_empty_texture_dir_tells_what_to_do(tmp_path, capsys):
    assert synth_main(["textures", "--texture-dir", str(tmp_path / "nowhere")]) == 2
    assert "make textures" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert (
        synth_main(
            [
                "sequence",
                "--out",
                str(tmp_path / "bag"),
                "--frames",
                "1",
                "--size",
                "32x24",
                "--texture-dir",
                str(tmp_path / "empty"),
            ]
        )
        == 2
    )
    assert "holds no photos" in capsys.readouterr().err
    (tmp_path / "broken").mkdir()
    (tmp_path / "broken" / "note.jpg").write_text("not a photo")
    assert (
        synth_main(
            [
                "sequence",
                "--out",
                str(tmp_path / "bag"),
                "--frames",
                "1",
                "--size",
                "32x24",
                "--texture-dir",
                str(tmp_path / "broken"),
                "--texture-split",
                "all",
            ]
        )
        == 2
    )
    assert "convert it to PNG or JPEG or remove it" in capsys.readouterr().err


def test_too_many_tiles_for_the_atlas_is_refused_with_advice(monkeypatch):
    monkeypatch.setattr(textures, "MAX_ATLAS_SIDE", 2 * (TILE + 2))  # room for 2 rows of 8 tiles
    tiles = [np.zeros((TILE, TILE, 3), np.float32)] * 17
    with pytest.raises(ValueError, match="limit of 16; use fewer photos or a smaller --tiles-per-photo"):
        textures.build_atlas(tiles)
    assert textures.build_atlas(tiles[:16]).num_tiles == 16


def test_blur_imu_validate_renders_with_the_photos_of_its_split(monkeypatch, photos):
    cfg = TextureConfig(photo_dirs=(str(photos),), split="all", tiles_per_photo=1)
    assert validate.validation_sequences(1, 1, 24, 32, textures=cfg)[0].textures == cfg
    seen = {}

    def capture(count, frames, first_seed, textures, **_):
        seen["textures"] = textures
        raise RuntimeError("rendering")

    monkeypatch.setattr(validate, "validation_sequences", capture)
    with pytest.raises(RuntimeError, match="rendering"):
        validate.main(["--texture-dir", str(photos), "--split", "development", "--sequences", "1"])
    assert seen["textures"] == TextureConfig(photo_dirs=(str(photos.resolve()),), split="development")


def test_bootstrap_samples_show_the_training_photos_only(photos):
    cfg = TextureConfig(procedural=2, photo_dirs=(str(photos),), split="train", tiles_per_photo=1)
    source = LinearBlurSource(textures=cfg)
    train = bank_tiles([photos], "train", tiles_per_photo=1, size=TILE)
    assert 0 < len(train.photos) < 5  # the others are held back
    assert len(source.tiles) == 2 + len(train.tiles)
    for tile, photo in zip(source.tiles[2:], train.tiles, strict=True):
        np.testing.assert_allclose(tile, srgb_to_linear(photo), atol=1e-6)


def test_make_textures_gathers_listed_photos_one_per_picture(tmp_path, capsys):
    wallpaper = tmp_path / "usr" / "Lake" / "contents" / "images"
    _write(wallpaper / "640x400.jpg", skimage.data.coffee()[:400, :600])
    _write(wallpaper / "1280x800.jpg", skimage.data.astronaut())
    _write(tmp_path / "usr" / "Lake" / "contents" / "screenshot.jpg", skimage.data.camera())
    single = _write(tmp_path / "usr" / "leaf.png", skimage.data.chelsea())
    entries = [{"package": "kde", "photos": [str(tmp_path / "usr" / "Lake"), str(single)]},
               {"package": "absent", "photos": [str(tmp_path / "nowhere.jpg")]}]  # fmt: skip
    out = tmp_path / "bank"
    assert [photo_sources.gather_debian(e, out) for e in entries] == [2, 0]
    assert "sudo apt-get install absent" in capsys.readouterr().err
    assert sorted(p.name for p in (out / "kde").iterdir()) == ["Lake.jpg", "leaf.png"]
    assert (out / "kde" / "Lake.jpg").read_bytes() == (wallpaper / "1280x800.jpg").read_bytes()  # the largest


def test_arrays_in_wheels_become_png_photos():
    rgb = skimage.data.coffee()
    name, data = photo_sources.decode_member("pkg/misc/face.dat", bz2.compress(rgb.tobytes()), list(rgb.shape))
    assert name == "face.png"
    np.testing.assert_array_equal(cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)[..., ::-1], rgb)
    buf = io.BytesIO()
    np.savez(buf, ascent=skimage.data.camera())
    name, data = photo_sources.decode_member("pywt/data/ascent.npz", buf.getvalue(), None)
    assert name == "ascent.png"
    grey = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    np.testing.assert_array_equal(grey, skimage.data.camera())
    assert photo_sources.decode_member("a/b/china.jpg", b"jpeg bytes", None) == ("china.jpg", b"jpeg bytes")
