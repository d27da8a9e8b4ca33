"""The headless-Chromium helpers the screenshot tests use: pixels land where the page draws them, and the text a
script writes is read back."""

from __future__ import annotations

import numpy as np
from PIL import Image

from nvsmask3d.testing.browser import page_text, screenshot

PAGE = """<!doctype html><html><body style="margin:0;background:#ffffff">
<div style="position:absolute;left:0;top:0;width:100px;height:50px;background:#ff0000"></div>
<p style="position:absolute;top:200px">static text</p>
<script>document.body.insertAdjacentHTML('beforeend', '<p>written by a script</p>')</script>
<style>p { color: #000 }</style></body></html>"""


def test_screenshot_has_the_page_size_and_its_pixels(chromium, tmp_path):
    page = tmp_path / "page.html"
    page.write_text(PAGE)
    out = screenshot(page.as_uri(), tmp_path / "shot.png", size=(320, 240))
    image = np.asarray(Image.open(out).convert("RGB"))
    assert image.shape == (240, 320, 3)
    assert tuple(image[25, 50]) == (255, 0, 0)  # inside the red box
    assert tuple(image[120, 250]) == (255, 255, 255)  # the white background


def test_page_text_reads_what_scripts_wrote_and_skips_code(chromium, tmp_path):
    page = tmp_path / "page.html"
    page.write_text(PAGE)
    text = page_text(page.as_uri()).splitlines()
    assert text == ["static text", "written by a script"]
