"""Crop regions as the calibration handles them: refused with a message that says what to change,
made valid, previewed, and stored in a product file without losing its comments."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from ihvs.calibration.crop import check_region, make_valid, parse_roi, preview_image, write_crop
from ihvs.config import load_product
from ihvs.crop import MAX_ASPECT, Crop
from ihvs.errors import ConfigError
from ihvs.yamlio import read_yaml

W, H = 424, 240


@pytest.mark.parametrize(
    "roi, says",
    [
        ("400,0,100,100", ["reaches outside the 424x240 image", "x+w <= 424"]),
        ("-5,10,100,100", ["reaches outside", "0 <= x"]),
        ("10,10,48,100", ["smaller than the 64x64 model input", "at least 64 px"]),
        ("0,0,420,80", ["aspect 5.2:1", "make it squarer"]),
    ],
)
def test_bad_regions_are_refused_with_what_to_change(roi, says):
    with pytest.raises(ConfigError) as error:
        check_region(parse_roi(roi), W, H, "--roi")
    message = str(error.value)
    assert message.startswith(f"--roi {parse_roi(roi).as_list()} refused: ")
    for part in says:
        assert part in message


def test_a_region_with_several_problems_names_them_all():
    with pytest.raises(ConfigError) as error:
        check_region(Crop(400, 0, 40, 200), W, H)
    assert "reaches outside" in str(error.value) and "smaller than" in str(error.value) and "aspect 5.0:1" in str(error.value)


@pytest.mark.parametrize("text", ["1,2,3", "a,b,c,d", "1.5,2,64,64", ""])
def test_a_malformed_roi_says_how_to_write_one(text):
    with pytest.raises(ConfigError, match="four whole pixel numbers X,Y,W,H"):
        parse_roi(text)


def test_a_good_region_passes_unchanged():
    crop = parse_roi(" 150, 60,120 ,96")
    assert check_region(crop, W, H) == Crop(150, 60, 120, 96)


@pytest.mark.parametrize(
    "box",
    [(-30, -10, 500, 300), (200, 100, 220, 110), (10, 100, 400, 130), (400, 200, 430, 250), (100, 0, 130, 240)],
)
def test_make_valid_gives_a_usable_region_that_holds_what_fits(box):
    crop = make_valid(*box, W, H)
    assert crop.problems(W, H) == []
    x0, y0, x1, y1 = max(box[0], 0), max(box[1], 0), min(box[2], W), min(box[3], H)
    assert crop.x <= x0 and crop.y <= y0 and crop.x + crop.w >= x1 and crop.y + crop.h >= y1
    assert max(crop.w / crop.h, crop.h / crop.w) <= MAX_ASPECT


def test_make_valid_grows_only_as_much_as_needed():
    assert make_valid(200, 100, 220, 110, W, H) == Crop(178, 73, 64, 64)
    assert make_valid(10, 100, 410, 130, W, H) == Crop(10, 65, 400, 100)


def test_the_preview_shows_the_frame_with_the_region_and_the_model_input_beside_it():
    rng = np.random.default_rng(0)
    frame = rng.integers(0, 255, (H, W, 3), dtype=np.uint8)
    crop = Crop(100, 50, 128, 96)
    image = preview_image(frame, crop, "caption")
    assert image.shape == (H + 22, W + 8 + H, 3)
    side = image[:H, W + 8 :]
    expected = np.repeat(np.repeat(crop.apply(frame), H // 64 + 1, 0), H // 64 + 1, 1)
    assert side.shape == (H, H, 3) and abs(float(side.mean()) - float(expected.mean())) < 2.0
    assert (image[crop.y, crop.x + 10] == (40, 220, 40)).all()  # the region's outline
    assert (image[crop.y + 40, crop.x + 40] == frame[crop.y + 40, crop.x + 40]).all()  # inside untouched


@pytest.fixture
def product_copy(tmp_path, product_path):
    path = tmp_path / "led.yaml"
    shutil.copy(product_path("led_package"), path)
    return path


def test_write_keeps_the_other_keys_and_the_comments(product_copy, product_path):
    before = product_copy.read_text()
    write_crop(product_copy, "hand", "SIM-HAND-01@424x240", Crop(190, 70, 70, 100))
    after = product_copy.read_text()
    assert load_product(product_copy).crops["hand"]["SIM-HAND-01@424x240"] == (190, 70, 70, 100)
    assert "    SIM-HAND-01@424x240: [190, 70, 70, 100]\n" in after
    changed = [(a, b) for a, b in zip(before.splitlines(), after.splitlines()) if a != b]
    assert len(before.splitlines()) == len(after.splitlines()) and len(changed) == 1
    assert "# the long axis; the suction point varies along it (robot Y)" in after
    original = load_product(product_path("led_package"))
    assert load_product(product_copy).model_dump(exclude={"crops"}) == original.model_dump(exclude={"crops"})


def test_write_adds_a_new_camera_key_beside_the_old_one(product_copy):
    write_crop(product_copy, "inhand", "D405-9@640x480", Crop(10, 20, 300, 200))
    crops = load_product(product_copy).crops["inhand"]
    assert crops == {"SIM-INHAND-01@424x240": (40, 15, 344, 172), "D405-9@640x480": (10, 20, 300, 200)}


def test_write_creates_the_crops_table_when_the_file_has_none(product_copy):
    document = read_yaml(product_copy)
    del document["crops"]
    from ihvs.yamlio import write_yaml

    write_yaml(product_copy, document)
    write_crop(product_copy, "hand", "S@424x240", Crop(0, 0, 64, 64))
    assert load_product(product_copy).crops == {"hand": {"S@424x240": (0, 0, 64, 64)}}


def test_write_refuses_a_region_that_does_not_fit_its_key_and_leaves_the_file_alone(product_copy):
    before = product_copy.read_text()
    with pytest.raises(ConfigError) as error:
        write_crop(product_copy, "hand", "SIM-HAND-01@424x240", Crop(400, 0, 100, 100))
    assert "crops.hand.SIM-HAND-01@424x240" in str(error.value) and "left as it was" in str(error.value)
    assert product_copy.read_text() == before
