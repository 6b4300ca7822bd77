"""tools/background, tools/train_classifier, tools/calibrate (called through their main())."""

import cv2
import numpy as np
import pytest

from fish_core.calibration import load_calibration
from fish_vision.background import load_background
from fish_vision.classifier import ColourLut, PixelSvm
from fish_vision.pipeline import Tracker
from fishrig_tools import background, calibrate, train_classifier


@pytest.fixture
def frames_dir(tmp_path, sim_rig):
    d = tmp_path / 'frames'
    d.mkdir()
    for k in range(5):
        img, _ = sim_rig.view.render(sim_rig.blank, (0.2 + 0.15 * k, 0.5))    # fish move, display blank
        cv2.imwrite(str(d / f'f{k:02d}.png'), img)
    return d


def test_background_from_folder_removes_moving_fish(tmp_path, frames_dir, sim_rig, capsys):
    out = tmp_path / 'bg.png'
    assert background.main(['--source', str(frames_dir), '--frames', '5', '--out', str(out)]) == 0
    bg = load_background(out)
    diff = np.abs(bg.astype(int) - sim_rig.background.astype(int))
    assert diff.max() < 30          # fish (~180 levels darker) gone; only sensor noise differs
    assert 'median of 5 frames' in capsys.readouterr().out


def test_background_bad_input(tmp_path, capsys):
    assert background.main(['--source', str(tmp_path / 'none.avi'), '--out', str(tmp_path / 'b.png')]) == 2
    err = capsys.readouterr().err
    assert 'error' in err and 'does not exist' in err and 'Traceback' not in err


def test_train_classifier_from_masks_and_from_points(tmp_path, sim_rig, capsys):
    school, virtual = (0.4, 0.5), (0.6, 0.5)
    img, _ = sim_rig.view.render(sim_rig.display(virtual), school)
    frame = tmp_path / 'frame.png'
    cv2.imwrite(str(frame), img)
    cv2.imwrite(str(tmp_path / 'bg.png'), sim_rig.background)
    real = sim_rig.view.fish_mask(school) > 0
    mask = np.zeros_like(img)
    mask[real] = (0, 0, 255)                      # red (R,G,B 255,0,0) = real
    # blue
    mask[(~real) & (np.abs(img.astype(int) - sim_rig.background.astype(int)).sum(2) > 60)] = (255, 0, 0)
    cv2.imwrite(str(tmp_path / 'mask.png'), mask)
    out = tmp_path / 'm'
    rc = train_classifier.main(['--frames', str(frame), '--masks', str(tmp_path / 'mask.png'),
                                '--background', str(tmp_path / 'bg.png'), '--out-dir', str(out)])
    assert rc == 0
    text = capsys.readouterr().out
    assert 'held-out accuracy' in text
    model = PixelSvm.load(out / 'classifier_model.npz')
    lut = ColourLut.load(out / 'classifier_lut.npz')
    assert lut.model_digest == model.digest()
    r = Tracker(sim_rig.background, lut, calibration=sim_rig.cal, kernel_size=5).process(img)
    assert r.centroid is not None
    # a few clicks on the command line instead of masks
    ys, xs = np.nonzero(real)
    pts = [f'{x},{y}' for x, y in zip(xs[::max(1, len(xs) // 5)], ys[::max(1, len(xs) // 5)])][:5]
    u, v = sim_rig.view.viewport_to_pixel(*virtual)
    rc = train_classifier.main(['--frames', str(frame), '--real', *pts, '--virtual', f'{u:.0f},{v:.0f}',
                                '--radius', '2', '--out-dir', str(tmp_path / 'm2')])
    assert rc == 0


@pytest.mark.parametrize('args,why', [
    (['--frames', 'nope.png', '--real', '1,1', '--virtual', '2,2'], 'does not exist'),
    (['--frames', '{frame}', '--real', '1;1', '--virtual', '2,2'], 'X,Y'),
    (['--frames', '{frame}', '--real', '5000,1', '--virtual', '2,2'], 'outside'),
    (['--frames', '{frame}'], 'no labels'),
    (['--frames', '{frame}', '--interactive'], 'display'),
])
def test_train_classifier_bad_input(tmp_path, capsys, monkeypatch, args, why):
    monkeypatch.delenv('DISPLAY', raising=False)
    monkeypatch.delenv('WAYLAND_DISPLAY', raising=False)
    frame = tmp_path / 'f.png'
    cv2.imwrite(str(frame), np.zeros((20, 30, 3), np.uint8))
    args = [a.format(frame=frame) for a in args]
    assert train_classifier.main(args + ['--out-dir', str(tmp_path / 'o')]) == 2
    assert why in capsys.readouterr().err


def test_calibrate_writes_one_file_both_halves(tmp_path, capsys):
    frame = tmp_path / 'frame.png'
    cv2.imwrite(str(frame), np.zeros((1080, 1280, 3), np.uint8))
    out = tmp_path / 'cal.yaml'
    rc = calibrate.main(['--frame', str(frame), '--left', '40', '--right', '1240', '--top', '100',
                         '--bottom', '980', '--display-points', '200,150', '1100,600',
                         '--camera-points', '300,250', '1000,800', '--out', str(out)])
    assert rc == 0
    cal = load_calibration(out)
    assert cal.camera_size == (1280, 1080)
    assert cal.camera_to_viewport(40, 100) == pytest.approx((0, 0))
    assert cal.viewport_to_display(*cal.camera_to_viewport(300, 250)) == pytest.approx((200, 150))
    assert cal.viewport_to_display(*cal.camera_to_viewport(1000, 800)) == pytest.approx((1100, 600))
    # only the display half again, keeping a..d
    rc = calibrate.main(['--keep', str(out), '--display-points', '0,0', '1366,768',
                         '--camera-points', '40,100', '1240,980', '--out', str(out)])
    assert rc == 0
    cal2 = load_calibration(out)
    assert (cal2.a, cal2.b) == (cal.a, cal.b) and cal2.e == pytest.approx(1366)
    assert 'wrote' in capsys.readouterr().out


@pytest.mark.parametrize('args,why', [
    (['--camera-size', '640', '480', '--left', '1'], 'all four'),
    (['--camera-size', '640', '480', '--left', '5', '--right', '5', '--top', '0', '--bottom', '9'],
     'enclose'),
    (['--left', '0', '--right', '5', '--top', '0', '--bottom', '9'], '--camera-size'),
    (['--camera-size', '640', '480', '--left', '0', '--right', '600', '--top', '0', '--bottom', '400',
      '--display-points', '1,1', '2,2'], 'go together'),
    (['--keep', '/nonexistent.yaml'], 'cannot read'),
])
def test_calibrate_bad_input(tmp_path, capsys, args, why):
    assert calibrate.main(args + ['--out', str(tmp_path / 'c.yaml')]) == 2
    assert why in capsys.readouterr().err
    assert not (tmp_path / 'c.yaml').exists()


def test_tools_have_help():
    for mod in (background, calibrate, train_classifier):
        with pytest.raises(SystemExit) as e:
            mod.main(['--help'])
        assert e.value.code == 0
