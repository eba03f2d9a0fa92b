"""Write the fuzzer's own small corpus (tests/fuzz/corpus/); run once, commit the files.

    python tests/fuzz/make_corpus.py

The shared real files of tests/data/vdb-samples are used as they are, not copied.
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
sys.path.insert(0, str(ROOT / "tests"))


def main() -> None:
    from test_cmd_advect_render import KEY_JSON, synthetic_result
    from vdbflow import SparseGrid, Transform, write_grids
    from vdbflow.io.result import save_result

    c = HERE / "corpus"
    rng = np.random.default_rng(14)
    xf = Transform.uniform(0.5, (0.25, -1.0, 3.0))
    ijk = rng.integers(-12, 12, size=(300, 3))
    vel = rng.normal(size=(300, 3)).astype(np.float32)
    meta = {
        "vdbflow_time": 0.125,
        "vdbflow_frame": np.int32(3),
        "vdbflow_substep": np.int32(0),
        "vdbflow_export_digest": "0123456789abcdef01234567",
    }
    g = SparseGrid.from_coords(ijk, vel, transform=xf, name="vel", vector_type="contravariant relative", metadata=meta)
    for comp in ("blosc", "zip", "none"):
        write_grids(c / "vdb" / f"vel_{comp}.vdb", [g], compression=comp)
    write_grids(c / "vdb" / "vel_half.vdb", [g], half=True, compression="zip")
    dens = SparseGrid.from_coords(ijk[:50], rng.random(50).astype(np.float32), transform=xf, name="density")
    write_grids(c / "vdb" / "two_grids_instance.vdb", [dens, dens.replace(name="copy"), g], compression="none")
    tiles = SparseGrid(
        name="tiled",
        transform=xf,
        value_type="float",
        leaf_origins=np.zeros((0, 3), np.int32),
        leaf_values=np.zeros((0, 8, 8, 8), np.float32),
        leaf_masks=np.zeros((0, 8, 8, 8), bool),
        tile_origins=np.array([[0, 0, 0], [128, 0, 0]]),
        tile_sizes=np.array([8, 128]),
        tile_values=np.array([1.5, -2.0], np.float32),
    )
    write_grids(c / "vdb" / "tiles.vdb", [tiles], compression="zip")

    (c / "json" / "key.json").write_text(KEY_JSON)
    shutil.copyfile(ROOT / "data" / "bird_contrails.svg", c / "svg" / "bird_contrails.svg")
    (c / "svg" / "shapes.svg").write_text(
        '<svg xmlns="http://www.w3.org/2000/svg" width="96" height="64" viewBox="0 0 48 32" data-frame="2">\n'
        '<g transform="translate(2,1) scale(1.5)">\n'
        '<path id="a" d="M 4 4 C 8 2 12 6 16 4 S 24 2 28 6 Q 30 8 32 6 T 36 6 A 4 3 30 0 1 40 10 Z" '
        'stroke="#f00" stroke-width="2" fill="none" data-depth="12"/>\n'
        '<circle id="c" cx="20" cy="20" r="5" stroke="blue" fill="rgba(0,255,0,0.5)"/>\n'
        '<rect id="r" x="2" y="20" width="8" height="6" rx="2" stroke="black" opacity="0.5"/>\n'
        '<polyline id="p" points="1,1 3,4 6,2 9,5" stroke="black" fill="none"/>\n'
        '<line id="l" x1="30" y1="30" x2="44" y2="24" stroke="black" data-depth-hint="20"/>\n'
        '<ellipse id="e" cx="38" cy="18" rx="4" ry="2" stroke="black" fill="none"/>\n'
        "</g></svg>\n"
    )
    save_result(c / "npz" / "result.npz", synthetic_result())


if __name__ == "__main__":
    main()
