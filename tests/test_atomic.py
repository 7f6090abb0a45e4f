"""Cache writes under concurrency: several processes on a cold cache, and a corrupt entry."""

from __future__ import annotations

import multiprocessing as mp
import os

import numpy as np
import pytest

from jepax.atomic import atomic_path, temp_sibling


def _build_block_scene(cache: str, queue) -> None:
    os.environ["JEPAX_CACHE"] = cache
    try:
        from jepax.envs.tabletop.env import TabletopEnv

        env = TabletopEnv(("block",), image_size=16)
        queue.put(("ok", int(env.model.nmeshvert), float(env.model.mesh_vert.sum())))
        env.close()
    except BaseException as e:  # noqa: BLE001 - the test reports it
        queue.put(("error", f"{type(e).__name__}: {e}"))


def test_processes_building_the_same_meshes_on_a_cold_cache_all_succeed_and_agree(tmp_path):
    ctx = mp.get_context("spawn")  # fresh interpreters: no in-process scene cache
    queue = ctx.Queue()
    procs = [ctx.Process(target=_build_block_scene, args=(str(tmp_path), queue)) for _ in range(4)]
    for p in procs:
        p.start()
    results = [queue.get(timeout=300) for _ in procs]
    for p in procs:
        p.join(60)
    assert all(r[0] == "ok" for r in results), results
    assert len({r[1:] for r in results}) == 1, results  # every process compiled the same meshes
    entries = sorted((tmp_path / "meshes").iterdir())
    assert entries and not [e for e in entries if ".tmp-" in e.name], entries


def test_a_truncated_cache_entry_is_rebuilt(tmp_path, monkeypatch):
    from jepax.envs.tabletop import scene

    monkeypatch.setenv("JEPAX_CACHE", str(tmp_path))
    mesh = scene.metaworld_assets_dir() / "objects" / "meshes" / "xyz_base" / "head.stl"
    v, f = scene._decimated_mesh(mesh, 0.8)
    (entry,) = (tmp_path / "meshes").iterdir()
    entry.write_bytes(entry.read_bytes()[:100])  # a disk that filled up mid-write
    v2, f2 = scene._decimated_mesh(mesh, 0.8)
    np.testing.assert_array_equal(v, v2)
    np.testing.assert_array_equal(f, f2)
    with np.load(entry) as z:  # and the entry on disk is whole again
        np.testing.assert_array_equal(z["f"], f)


def test_atomic_path_leaves_the_destination_alone_when_the_writer_fails(tmp_path):
    dest = tmp_path / "x.json"
    dest.write_text("old")
    with pytest.raises(RuntimeError), atomic_path(dest) as tmp:
        tmp.write_text("half")
        raise RuntimeError("killed")
    assert dest.read_text() == "old" and list(tmp_path.iterdir()) == [dest]
    a, b = temp_sibling(dest), temp_sibling(dest)
    assert a != b and a.suffix == ".json" and a.parent == dest.parent
