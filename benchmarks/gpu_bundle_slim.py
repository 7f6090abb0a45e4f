"""Slimmer copies of two wheels for the GPU bundle (`benchmarks/gpu_bundle.sh`).

    python benchmarks/gpu_bundle_slim.py metaworld  .gpu_bundle/metaworld-3.0.0-py3-none-any.whl
    python benchmarks/gpu_bundle_slim.py hdf5plugin .gpu_bundle/hdf5plugin-7.1.0-...whl

Each rewrites the wheel in place, under its own name, with a fresh RECORD:

metaworld   every Python file of the package, and of its ``assets/`` only the files the tabletop
            scene (`jepax.envs.tabletop.scene`) reads: the two scene includes and the arm's
            include, the table and arm meshes (STL), the three textures, and the
            ``sawyer_xyz/*.xml`` files (the scene's ``meshdir``, which must exist as a folder
            since the arm's mesh paths go through it). 37 MB -> ~3 MB. `check_metaworld`
            compiles every asset's scene against the slim copy, so a file missed here fails the
            bundle, not the GPU run.
hdf5plugin  only the LZ4 filter plugin (what ``jepax collect codec=lz4`` writes and the reader
            needs) of its twelve; its import-time ``register(force=False)`` registers the
            filters whose plugin is present (the original logs one error per missing plugin).
            46 MB -> ~0.6 MB.
"""

from __future__ import annotations

import base64
import hashlib
import sys
import zipfile
from collections.abc import Callable
from pathlib import Path

METAWORLD_ASSETS = (
    "scene/basic_scene.xml",
    "objects/assets/xyz_base.xml",
    "objects/assets/xyz_base_dependencies.xml",
    "objects/meshes/table/",
    "objects/meshes/xyz_base/",
    "textures/wood2.png",
    "textures/floor2.png",
    "textures/metal.png",
    "sawyer_xyz/",
)
"""Paths under ``metaworld/assets/`` kept (a trailing ``/``: every file of that folder; of
``sawyer_xyz/`` only its XML files)."""

HDF5PLUGIN_KEEP = ("libh5lz4",)
HDF5PLUGIN_REGISTER = "register(force=False)"
HDF5PLUGIN_REGISTER_PRESENT = (
    "register(\n"
    "    filters=[n for n in FILTERS if glob.glob(os.path.join(PLUGIN_PATH, f'libh5{n}.*'))],\n"
    "    force=False,\n"
    ")  # slim bundle copy: only the filters whose plugin file is present\n"
)


def _record_line(name: str, data: bytes) -> str:
    digest = base64.urlsafe_b64encode(hashlib.sha256(data).digest()).rstrip(b"=").decode()
    return f"{name},sha256={digest},{len(data)}"


def repack(wheel: Path, keep: Callable[[str], bool], patch: dict[str, Callable[[bytes], bytes]]):
    """Rewrite ``wheel`` keeping the entries ``keep`` accepts (dist-info always), each patched
    by ``patch[name]`` where given, with RECORD regenerated."""
    with zipfile.ZipFile(wheel) as z:
        infos = [i for i in z.infolist() if not i.is_dir()]
        record = next(i.filename for i in infos if i.filename.endswith(".dist-info/RECORD"))
        dist_info = record.rsplit("/", 1)[0] + "/"
        kept = [
            (i, z.read(i))
            for i in infos
            if i.filename != record and (i.filename.startswith(dist_info) or keep(i.filename))
        ]
    for n, (info, data) in enumerate(kept):
        if info.filename in patch:
            kept[n] = (info, patch[info.filename](data))
    missing = set(patch) - {i.filename for i, _ in kept}
    if missing:
        raise SystemExit(f"{wheel.name}: nothing to patch at {sorted(missing)}")
    lines = [_record_line(i.filename, d) for i, d in kept] + [f"{record},,"]
    tmp = wheel.with_suffix(".tmp")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED, compresslevel=9) as z:
        for info, data in kept:
            zi = zipfile.ZipInfo(info.filename, info.date_time)
            zi.external_attr = info.external_attr
            zi.compress_type = zipfile.ZIP_DEFLATED
            z.writestr(zi, data)
        z.writestr(record, "\n".join(lines) + "\n")
    tmp.replace(wheel)
    return len(kept)


def keep_metaworld(name: str) -> bool:
    if not name.startswith("metaworld/"):
        return True
    if not name.startswith("metaworld/assets/"):
        return name.endswith(".py") or name.endswith("py.typed")
    rel = name[len("metaworld/assets/") :]
    for k in METAWORLD_ASSETS:
        if k == "sawyer_xyz/":
            if rel.startswith(k) and rel.endswith(".xml") and "/" not in rel[len(k) :]:
                return True
        elif (k.endswith("/") and rel.startswith(k)) or rel == k:
            return True
    return False


def keep_hdf5plugin(name: str) -> bool:
    if name.startswith("hdf5plugin/plugins/"):
        return name.rsplit("/", 1)[1].startswith(tuple(f"{k}." for k in HDF5PLUGIN_KEEP))
    return name != "hdf5plugin/test.py"


def _patch_register(data: bytes) -> bytes:
    text = data.decode()
    if text.count(HDF5PLUGIN_REGISTER) != 1 or not text.rstrip().endswith(HDF5PLUGIN_REGISTER):
        raise SystemExit("hdf5plugin/_utils.py: its last line is not register(force=False)")
    return (text.rstrip()[: -len(HDF5PLUGIN_REGISTER)] + HDF5PLUGIN_REGISTER_PRESENT).encode()


def main() -> None:
    if len(sys.argv) != 3 or sys.argv[1] not in ("metaworld", "hdf5plugin"):
        raise SystemExit(__doc__)
    kind, wheel = sys.argv[1], Path(sys.argv[2])
    before = wheel.stat().st_size
    if kind == "metaworld":
        n = repack(wheel, keep_metaworld, {})
    else:
        n = repack(wheel, keep_hdf5plugin, {"hdf5plugin/_utils.py": _patch_register})
    print(f"{wheel.name}: {before / 1e6:.1f} MB -> {wheel.stat().st_size / 1e6:.1f} MB ({n} files)")


if __name__ == "__main__":
    main()
