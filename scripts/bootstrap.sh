#!/usr/bin/env bash
# Install what lfsim needs on a fresh Debian machine, idempotently:
#   Debian packages (LLVM >= 16 shared library for Dr.Jit's CPU backend, python3-venv, Mesa EGL
#   for off-screen pyvista pictures),
#   a virtual environment in .venv with lfsim and its Python dependencies.
# Re-running is cheap: each step is skipped when already done.
set -euo pipefail
cd "$(dirname "$0")/.."

apt_pkgs=()
if [ -z "${DRJIT_LIBLLVM_PATH:-}" ] && ! compgen -G "/usr/lib/*/libLLVM-1[6-9]*.so*" >/dev/null \
   && ! compgen -G "/usr/lib/*/libLLVM-[2-9][0-9]*.so*" >/dev/null; then
  apt_pkgs+=(libllvm19)
fi
# Off-screen 3-D pictures (pyvista/VTK through EGL on Mesa, no X server): lfsim display show
compgen -G "/usr/lib/*/libEGL.so.1" >/dev/null || apt_pkgs+=(libegl1)
compgen -G "/usr/lib/*/libEGL_mesa.so.0" >/dev/null || apt_pkgs+=(libegl-mesa0)
compgen -G "/usr/lib/*/dri/swrast_dri.so" >/dev/null || apt_pkgs+=(libgl1-mesa-dri)
# The study report's browser test: Playwright drives Debian's headless Chromium (no download)
command -v chromium >/dev/null || apt_pkgs+=(chromium)
python3 -m venv --help >/dev/null 2>&1 || apt_pkgs+=(python3-venv)
python3 -c "import ensurepip" >/dev/null 2>&1 || apt_pkgs+=(python3-venv)
if ((${#apt_pkgs[@]})); then
  echo "bootstrap: installing Debian packages: ${apt_pkgs[*]}"
  SUDO=""; [ "$(id -u)" = 0 ] || SUDO=sudo
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${apt_pkgs[@]}" >/dev/null
fi

[ -x .venv/bin/python ] || python3 -m venv .venv
stamp=.venv/.lfsim-installed
want=$(sha256sum pyproject.toml | cut -c1-16)
if [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
  echo "bootstrap: installing lfsim and its Python dependencies into .venv"
  .venv/bin/python -m pip install -q --disable-pip-version-check --upgrade pip 2>&1 | grep -v '^WARNING: Location' || true
  .venv/bin/python -m pip install -q --disable-pip-version-check -e '.[test]' 2>&1 | grep -v '^WARNING: Location' || true
  .venv/bin/python -c "import lfsim, drjit, mitsuba, tensorstore, zarr" 
  echo "$want" > "$stamp"
fi
