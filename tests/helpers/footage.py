"""Real footage nobody on the project made: idtracker.ai's test_A.avi (GPL, fetched, never committed)."""

import hashlib
import os
import subprocess
import sys
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
CACHE = ROOT / '.cache' / 'idtrackerai'
WHEEL = 'idtrackerai-6.0.14-py3-none-any.whl'
MEMBER = 'idtrackerai/data/test_A.avi'
SHA256 = 'f126c0d1e74f16373a9116bd189970736fb2de7fcd4c00195a64d94d2a2b08d7'
SIZE = (1160, 938)
FRAMES = 501


def sha256(path):
    h = hashlib.sha256()
    with open(path, 'rb') as fh:
        for block in iter(lambda: fh.read(1 << 20), b''):
            h.update(block)
    return h.hexdigest()


def fetch():
    """Path of test_A.avi (downloaded once into .cache/, checksum verified); RuntimeError if impossible."""
    avi = CACHE / 'test_A.avi'
    if avi.exists() and sha256(avi) == SHA256:
        return avi
    CACHE.mkdir(parents=True, exist_ok=True)
    wheel = CACHE / WHEEL
    if not wheel.exists():
        r = subprocess.run([sys.executable, '-m', 'pip', 'download', '--no-deps', 'idtrackerai==6.0.14',
                            '-d', str(CACHE)], capture_output=True, text=True)
        if r.returncode != 0 or not wheel.exists():
            raise RuntimeError(f'pip download idtrackerai==6.0.14 failed: {r.stderr.strip()[-300:]}')
    with zipfile.ZipFile(wheel) as zf:
        tmp = avi.with_suffix('.part')
        with zf.open(MEMBER) as src, open(tmp, 'wb') as dst:
            while block := src.read(1 << 20):
                dst.write(block)
        os.replace(tmp, avi)
    digest = sha256(avi)
    if digest != SHA256:
        raise RuntimeError(f'{avi}: sha256 {digest} != expected {SHA256}')
    return avi


def frames(path, every=1):
    import cv2
    cap = cv2.VideoCapture(str(path))
    k = 0
    try:
        while True:
            if k % every == 0:
                ok, f = cap.read()
                if not ok:
                    return
                yield f
            elif not cap.grab():        # skipped frames are not decoded into images
                return
            k += 1
    finally:
        cap.release()
