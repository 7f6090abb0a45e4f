#!/usr/bin/env bash
# The wheels that benchmarks/gpu_check.sh needs on a GPU machine that has only its own Python
# (3.12 with CUDA PyTorch, Lightning, transformers, h5py, einops, matplotlib, tensorboard,
# imageio, numpy, scipy, no network), downloaded here into an ignored folder that travels with
# the working tree (64 MiB in all: this script fails past LIMIT_MIB, bundle + working tree).
#
#   bash benchmarks/gpu_bundle.sh                 # .gpu_bundle/ for CPython 3.12, x86-64
#   PYVER=3.11 BUNDLE=.gpu_dry/bundle bash benchmarks/gpu_bundle.sh   # another Python (dry run)
#
# In the bundle (one version each, the versions this repository is tested with):
#   mujoco 3.3.7, PyOpenGL (MuJoCo's EGL context), gymnasium + Farama-Notifications,
#   hydra-core + omegaconf + antlr4-python3-runtime 4.9.3 (built here: it has no wheel),
#   fast-simplification (the arm's mesh decimation), stable-worldmodel 0.1.1 + loguru (the LeWM
#   step the jepax step is timed against),
#   metaworld 3.0.0 slimmed to the files the tabletop scene reads (37 -> ~3 MB) and
#   hdf5plugin slimmed to its LZ4 filter (46 -> ~0.3 MB): benchmarks/gpu_bundle_slim.py;
#   gl/*.deb: the GL loaders (libEGL, libOpenGL, libGL, libGLX, libglvnd), unpacked by the
#   check only where the machine has no libEGL.
# Left out (they do not fit, and nothing the check runs needs them): dm_control (56 MB, only
# LeWM's Reacher env), libigl (14 MB, only SDF descriptors of user meshes), hdf5plugin's other
# eleven filters (Blosc etc.: only LeWM's released files), and the LeWM envs' extras (pygame,
# pymunk, shapely, ogbench): the check collects the tabletop suite only.
set -euo pipefail
cd "$(dirname "$0")/.."
PYVER=${PYVER:-3.12}
BUNDLE=${BUNDLE:-.gpu_bundle}
LIMIT_MIB=${LIMIT_MIB:-55}
HOST_PY=${HOST_PY:-.venv/bin/python}  # a Python with pip (and, for the check, mujoco) here
[ -x "$HOST_PY" ] || HOST_PY=python3

# name==version, one each (pyproject's pins; the rest as tested here)
BINARY=(
  mujoco==3.3.7
  metaworld==3.0.0
  hdf5plugin==7.1.0
  fast-simplification==0.2.0
  pyopengl==4.0.0
  gymnasium==1.4.0
  farama-notifications==0.0.6
  hydra-core==1.3.8
  omegaconf==2.3.1
  stable-worldmodel==0.1.1
  loguru==0.8.0
)
SDIST=(antlr4-python3-runtime==4.9.3)
GL_DEBS=(libegl1 libglvnd0 libopengl0 libgl1 libglx0)

rm -rf "$BUNDLE"
mkdir -p "$BUNDLE/gl"
pip_quiet() { grep -v -e "^WARNING: Location" -e "^Looking in" || true; }

"$HOST_PY" -m pip download -q --no-deps --only-binary=:all: --python-version "$PYVER" \
  --implementation cp --platform manylinux2014_x86_64 --platform manylinux_2_17_x86_64 \
  --platform manylinux_2_24_x86_64 --platform manylinux_2_27_x86_64 \
  --platform manylinux_2_28_x86_64 -d "$BUNDLE" "${BINARY[@]}" 2>&1 | pip_quiet
"$HOST_PY" -m pip wheel -q --no-deps -w "$BUNDLE" "${SDIST[@]}" 2>&1 | pip_quiet

"$HOST_PY" benchmarks/gpu_bundle_slim.py metaworld "$BUNDLE"/metaworld-*.whl
"$HOST_PY" benchmarks/gpu_bundle_slim.py hdf5plugin "$BUNDLE"/hdf5plugin-*.whl

# The GL loaders, for a machine without them (optional here: no apt-get, no debs).
if command -v apt-get >/dev/null 2>&1; then
  lists=$(mktemp -d -t gpu_bundle_apt.XXXXXX)  # amd64 package lists of their own
  mkdir -p "$lists/partial"
  o="-oAPT::Architecture=amd64 -oAPT::Architectures=amd64 -oDir::State::Lists=$lists"
  # shellcheck disable=SC2086
  { apt-get $o update -qq && (cd "$BUNDLE/gl" && apt-get $o download "${GL_DEBS[@]}"); } \
    >/dev/null 2>&1 || echo "gpu_bundle: GL loader debs not downloaded (the check needs libEGL there)"
  rm -rf "$lists"
else
  echo "gpu_bundle: no apt-get; GL loader debs not bundled (the check needs libEGL there)"
fi

# The slim metaworld must hold every file the tabletop scene reads: compile each asset's scene
# against it (both slim wheels are pure Python or Python-version free, so HOST_PY installs them
# whatever PYVER is; needs mujoco and h5py in HOST_PY, skipped with a line otherwise).
if "$HOST_PY" -c "import mujoco, h5py" 2>/dev/null; then
  site=$(mktemp -d)
  "$HOST_PY" -m pip install -q --no-index --no-deps --no-compile --target "$site" \
    "$BUNDLE"/metaworld-*.whl "$BUNDLE"/hdf5plugin-*.whl 2>&1 | pip_quiet
  JEPAX_CACHE="$site/cache" PYTHONPATH="$site:src" "$HOST_PY" - "$site" <<'EOF'
import importlib.util, sys
import h5py, hdf5plugin
from jepax.envs.tabletop.assets import ASSETS
from jepax.envs.tabletop.scene import compile_scene, metaworld_assets_dir
assert str(metaworld_assets_dir()).startswith(sys.argv[1]), metaworld_assets_dir()
assert h5py.h5z.filter_avail(hdf5plugin.LZ4.filter_id), "slim hdf5plugin: no LZ4 filter"
names = list(ASSETS)
for i in range(0, len(names), 3):
    compile_scene(tuple(ASSETS[n] for n in names[i : i + 3]))
print(f"gpu_bundle: the slim metaworld compiles all {len(names)} assets' scenes; LZ4 filter ok")
EOF
  rm -rf "$site"
else
  echo "gpu_bundle: slim metaworld not checked (no mujoco in $HOST_PY)"
fi

# The commit the wheels were fetched for: the check records it where its copy has no .git.
"$HOST_PY" - "$BUNDLE/SOURCE.json" "$PYVER" <<'EOF'
import json, subprocess, sys
from datetime import datetime, timezone
git = lambda *a: subprocess.run(["git", *a], capture_output=True, text=True).stdout
doc = {
    "commit": git("rev-parse", "HEAD").strip() or None,
    "modified_files": len(git("status", "--porcelain", "--untracked-files=no").splitlines()),
    "bundle_built": datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
    "python": sys.argv[2],
}
open(sys.argv[1], "w").write(json.dumps(doc, indent=1) + "\n")
EOF

# Sizes: every file, the bundle, and what travels (the working tree git sees + the bundle).
(cd "$BUNDLE" && find . -type f -printf '%s %P\n' | sort -k2 \
  | awk '{ printf "  %7.2f MiB  %s\n", $1 / 1048576, $2 }')
bundle=$(find "$BUNDLE" -type f -printf '%s\n' | awk '{ s += $1 } END { print s + 0 }')
tree=$(git ls-files -z -c -o --exclude-standard | xargs -0 -r stat -c %s 2>/dev/null \
  | awk '{ s += $1 } END { print s + 0 }')
awk -v b="$bundle" -v t="$tree" -v l="$LIMIT_MIB" 'BEGIN {
  printf "gpu_bundle: bundle %.1f MiB + working tree %.1f MiB = %.1f MiB (limit %d MiB)\n",
    b / 1048576, t / 1048576, (b + t) / 1048576, l
  exit (b + t > l * 1048576) }' || { echo "gpu_bundle: over the limit" >&2; exit 1; }
