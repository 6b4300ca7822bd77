"""SVM -> exact colour LUT, model/LUT files, calibration files."""

import os
import zipfile

import numpy as np
import pytest

from fish_core.calibration import Calibration, CalibrationError, load_calibration, save_calibration
from fish_vision.classifier import ColourLut, ModelError, PixelSvm, index_to_rgb, train_svm


def test_svm_separates_held_out_pixels(trained):
    model, lut, report, stats = trained
    assert report['accuracy'] > 0.99
    assert report['max_abs_diff_vs_sklearn'] < 1e-9


def test_lut_equals_svm_decision_on_every_colour_of_a_sample(trained):
    model, lut, _, _ = trained
    rng = np.random.default_rng(7)
    sample = rng.integers(0, 1 << 24, 400_000)
    # plus a dense block around the decision surface, where a quantised table would fail
    f = model.decision_function(index_to_rgb(sample))
    near = sample[np.abs(f) < 0.05]
    assert len(near) > 100
    rgb = index_to_rgb(near)
    around = (rgb[:, None, :] + np.stack(np.meshgrid([-1, 0, 1], [-1, 0, 1], [-1, 0, 1], indexing='ij'),
                                         -1).reshape(-1, 3)[None]).reshape(-1, 3).clip(0, 255)
    idx = np.concatenate([sample, around[:, 0] << 16 | around[:, 1] << 8 | around[:, 2]])
    decision = model.decision_function(index_to_rgb(idx)) > 0
    assert np.array_equal(lut.table[idx], decision)
    bgr = index_to_rgb(idx)[:, ::-1].astype(np.uint8)
    assert np.array_equal(lut.is_real_bgr(bgr), model.is_real_bgr(bgr))


def test_lut_compiler_matches_exhaustive_evaluation_on_a_small_model():
    rng = np.random.default_rng(3)
    real = np.clip(rng.normal(40, 25, (300, 3)), 0, 255).astype(np.uint8)
    virt = np.clip(rng.normal((60, 140, 200), 30, (300, 3)), 0, 255).astype(np.uint8)
    model, _ = train_svm(real, virt, C=10.0, gamma=2.0)
    table, _ = model.compile_lut()
    # every colour of a 64 x 64 x 64 sub-cube straddling the boundary, exhaustively
    g = np.arange(32, 160, 2)
    r, gg, b = np.meshgrid(g, g, g, indexing='ij')
    idx = (r << 16 | gg << 8 | b).ravel()
    assert np.array_equal(table[idx], model.decision_function(index_to_rgb(idx)) > 0)


def test_model_and_lut_files_round_trip(tmp_path, trained):
    model, lut, _, _ = trained
    model.save(tmp_path / 'model.npz')
    again = PixelSvm.load(tmp_path / 'model.npz')
    rgb = np.random.default_rng(0).integers(0, 256, (1000, 3))
    assert np.array_equal(again.decision_function(rgb), model.decision_function(rgb))
    assert again.digest() == model.digest()
    lut.save(tmp_path / 'lut.npz')
    assert os.path.getsize(tmp_path / 'lut.npz') < 2_200_000
    lut2 = ColourLut.load(tmp_path / 'lut.npz')
    assert np.array_equal(lut2.table, lut.table) and lut2.model_digest == model.digest()
    assert not [p for p in os.listdir(tmp_path) if p.startswith('.tmp')]


def test_bad_model_files(tmp_path, trained):
    model, lut, _, _ = trained
    with pytest.raises(ModelError, match='does not exist'):
        PixelSvm.load(tmp_path / 'nope.npz')
    (tmp_path / 'junk.npz').write_bytes(b'not a zip at all')
    with pytest.raises(ModelError, match='not a valid .npz'):
        ColourLut.load(tmp_path / 'junk.npz')
    model.save(tmp_path / 'model.npz')
    data = (tmp_path / 'model.npz').read_bytes()
    (tmp_path / 'trunc.npz').write_bytes(data[:len(data) // 2])
    with pytest.raises(ModelError):
        PixelSvm.load(tmp_path / 'trunc.npz')
    np.savez(tmp_path / 'pickled.npz', kind=np.array(['x', None], dtype=object), bits=np.zeros(3))
    with pytest.raises(ModelError):
        ColourLut.load(tmp_path / 'pickled.npz')
    with pytest.raises(ModelError, match='lacks arrays: bits'):
        ColourLut.load(tmp_path / 'model.npz')           # a model is not a LUT
    np.savez(tmp_path / 'short.npz', kind=np.array('fishrig-colour-lut-v1'), bits=np.zeros(10, np.uint8))
    with pytest.raises(ModelError, match='bits'):
        ColourLut.load(tmp_path / 'short.npz')
    arrays = model.to_arrays()
    arrays['gamma'] = np.array([-1.0])
    np.savez(tmp_path / 'neg.npz', **arrays)
    with pytest.raises(ModelError, match='gamma'):
        PixelSvm.load(tmp_path / 'neg.npz')
    with zipfile.ZipFile(tmp_path / 'empty.npz', 'w'):
        pass
    with pytest.raises(ModelError, match='lacks'):
        PixelSvm.load(tmp_path / 'empty.npz')


def test_training_needs_both_classes():
    with pytest.raises(ModelError, match='at least 4'):
        train_svm(np.zeros((10, 3), np.uint8), np.zeros((2, 3), np.uint8))


# --- calibration ------------------------------------------------------------------------------
def test_calibration_round_trip(tmp_path):
    cam = Calibration.camera_from_boundaries(left=40, right=1240, top=100, bottom=980)
    cal0 = Calibration(**cam, camera_size=(1280, 1080))
    # two points shown at display pixels, seen in the camera, converted to viewport
    display_pts = [(200.0, 150.0), (1100.0, 600.0)]
    viewport_pts = [cal0.camera_to_viewport(300, 250), cal0.camera_to_viewport(1000, 800)]
    disp = Calibration.display_from_points(display_pts, viewport_pts)
    cal = Calibration(**cam, **disp, camera_size=(1280, 1080), display_size=(1366, 768), notes={'by': 'test'})
    save_calibration(tmp_path / 'cal.yaml', cal)
    back = load_calibration(tmp_path / 'cal.yaml')
    assert back == cal
    assert back.camera_to_viewport(40, 100) == pytest.approx((0, 0))
    assert back.camera_to_viewport(1240, 980) == pytest.approx((1, 1))
    for (px, py), (x, y) in zip(display_pts, viewport_pts):
        assert back.viewport_to_display(x, y) == pytest.approx((px, py))
        assert back.display_to_viewport(px, py) == pytest.approx((x, y))
    assert back.viewport_to_camera(*back.camera_to_viewport(123, 456)) == pytest.approx((123, 456))
    assert [p for p in os.listdir(tmp_path)] == ['cal.yaml']


@pytest.mark.parametrize('text,why', [
    ('a: [1, 2', 'not valid YAML'),
    ('- 1\n- 2\n', 'mapping'),
    ('a: 0.0\n', 'non-zero'),
    ('a: .nan\n', 'finite'),
    ('zz: 1\n', 'unknown keys'),
    ('camera_size: [0, 10]\n', 'camera_size'),
])
def test_bad_calibration_files(tmp_path, text, why):
    (tmp_path / 'c.yaml').write_text(text)
    with pytest.raises(CalibrationError, match=why):
        load_calibration(tmp_path / 'c.yaml')


def test_missing_calibration_file(tmp_path):
    with pytest.raises(CalibrationError, match='cannot read'):
        load_calibration(tmp_path / 'missing.yaml')
    with pytest.raises(CalibrationError):
        Calibration.camera_from_boundaries(10, 10, 0, 5)
