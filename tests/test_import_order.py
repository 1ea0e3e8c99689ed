"""CoACD, once used, must not break pycolmap's image reading in the same process.

coacd 1.0.14 loaded before pycolmap 4.2 makes pycolmap's image reader crash the process
(SIGSEGV); a batch worker can cage a 3D log (CoACD) and then reconstruct a colour log
(pycolmap). Run in a subprocess, so a crash is a failed test rather than a dead run.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap

SCRIPT = textwrap.dedent("""
    import tempfile
    from pathlib import Path

    import numpy as np
    import trimesh
    from PIL import Image

    from scan2cage.geometry.simplify import SimplifyOptions, coacd_parts

    coacd_parts(trimesh.creation.icosphere(1), SimplifyOptions(max_convex_hull=1))
    import pycolmap

    folder = Path(tempfile.mkdtemp())
    (folder / "img").mkdir()
    pixels = (np.random.default_rng(0).random((96, 128)) * 255).astype(np.uint8)
    Image.fromarray(pixels).save(folder / "img" / "a.png")
    pycolmap.extract_features(folder / "db.db", folder / "img")
    print("read ok")
""")


def test_pycolmap_reads_images_after_coacd_ran():
    done = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip().endswith("read ok")
