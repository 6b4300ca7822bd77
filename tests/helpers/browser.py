"""A real headless Chromium (Debian's package) driven by Playwright, for the console's browser tests
and benchmarks. Playwright's own browser download does not work here: the Debian binary is used."""

import shutil
import tempfile
from contextlib import contextmanager

from helpers.sysdeps import ensure

CHROMIUM = '/usr/bin/chromium'
ARGS = [
    '--headless',
    '--no-sandbox',
    '--disable-gpu',
    '--disable-quic',
    '--no-first-run',
    '--disable-background-networking',
    '--disable-component-update',
    '--disable-sync',
]


def ensure_chromium():
    ensure('chromium')


def niced_chromium(folder, inc=10):
    """A wrapper executable that starts Debian's chromium at nice ``inc`` (benchmarks: a browser that
    yields the CPU to the rig's nodes)."""
    import os

    path = os.path.join(folder, 'chromium-nice')
    with open(path, 'w') as fh:
        fh.write(f'#!/bin/sh\nexec nice -n {int(inc)} {CHROMIUM} "$@"\n')
    os.chmod(path, 0o755)
    return path


@contextmanager
def context(pw, viewport=(1600, 1000), bypass_csp=True, executable=CHROMIUM):
    """A fresh persistent context (own --user-data-dir) of headless Chromium from Playwright ``pw``.

    bypass_csp lets Playwright evaluate the tests' JavaScript expressions on a page whose Content
    Security Policy forbids eval (the console's); a test checks the page under its policy too."""
    profile = tempfile.mkdtemp(prefix='fishrig-chromium-')
    try:
        ctx = pw.chromium.launch_persistent_context(
            profile,
            executable_path=executable,
            headless=True,
            args=ARGS,
            viewport={'width': viewport[0], 'height': viewport[1]},
            bypass_csp=bypass_csp,
        )
        try:
            yield ctx
        finally:
            ctx.close()
    finally:
        shutil.rmtree(profile, ignore_errors=True)


@contextmanager
def playwright():
    from playwright.sync_api import sync_playwright

    ensure_chromium()
    with sync_playwright() as pw:
        yield pw


@contextmanager
def browser_context(viewport=(1600, 1000), bypass_csp=True):
    with playwright() as pw, context(pw, viewport, bypass_csp) as ctx:
        yield ctx
