"""Redraw the pictures of docs/ from a run of ``cadadapt demo``.

    python docs/make_pictures.py [--demo DIR]

Runs ``cadadapt demo`` into DIR (default: a temporary folder) unless DIR
already holds one, then copies its figure-5 plots (the fuselage grid in its
own (u, v) before and after, for each method) and the junction picture into
docs/ (full-colour PNGs, no palette), and renders the demo's HTML page to ``docs/demo_page.png``.

The page is rendered by WeasyPrint (HTML to PDF) and pypdfium2 (PDF to PNG),
which are not dependencies of cadadapt: ``pip install weasyprint pypdfium2``
first (no browser is needed).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

DOCS = Path(__file__).resolve().parent


def render_page(index: Path, png: Path, width_px: int = 1500) -> None:
    """The HTML page as one PNG, as a browser window ``width_px`` wide would show it."""
    import pypdfium2 as pdfium
    import weasyprint

    html = weasyprint.HTML(filename=str(index), base_url=str(index.parent) + "/")
    # One tall page, so the picture is the whole page without page breaks.
    css = weasyprint.CSS(string=f"@page {{ size: {width_px}px 9000px; margin: 0 }}")
    doc = html.render(stylesheets=[css])
    with tempfile.TemporaryDirectory() as tmp:
        pdf_path = Path(tmp) / "page.pdf"
        doc.write_pdf(pdf_path)
        pdf = pdfium.PdfDocument(str(pdf_path))
        image = pdf[0].render(scale=1.0).to_pil()
        # Crop the empty end of the tall page.
        ink = np.flatnonzero(np.asarray(image.convert("L")).min(axis=1) < 250)
        bottom = min(int(ink[-1]) + 20, image.height) if len(ink) else image.height
        _save_small(image.crop((0, 0, image.width, bottom)), png)


def _save_small(image, png: Path) -> None:
    """Write ``image`` as a full-colour RGB PNG (no palette: colour bars keep
    their gradients), compressed losslessly."""
    tmp_png = png.with_suffix(".tmp.png")
    image.convert("RGB").save(tmp_png, optimize=True)
    tmp_png.replace(png)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--demo", type=Path, help="folder of a demo run (run it there if empty)")
    args = ap.parse_args(argv)
    demo = args.demo or Path(tempfile.mkdtemp(prefix="cadadapt_demo_"))
    if not (demo / "index.html").is_file():
        subprocess.run([sys.executable, "-m", "cadadapt", "demo", "--out", str(demo)], check=True)
    for src, dst in (("fuselage_face8_uv_nurbs.png", "fuselage_uv_nurbs.png"),
                     ("fuselage_face8_uv_rbf.png", "fuselage_uv_rbf.png"),
                     ("junction_before_after.png", "junction_before_after.png"),
                     ("cad_distance_nurbs_rbf.png", "cad_distance_nurbs_rbf.png"),
                     ("displacement_nurbs_rbf.png", "displacement_nurbs_rbf.png"),
                     ("model_grid.png", "model_grid.png")):
        from PIL import Image

        _save_small(Image.open(demo / src), DOCS / dst)
    render_page(demo / "index.html", DOCS / "demo_page.png")
    print(f"docs/ redrawn from {demo}")


if __name__ == "__main__":
    main()
