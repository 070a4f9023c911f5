#!/usr/bin/env bash
# Set up the project's virtual environment on a fresh machine: apt packages where missing, a venv,
# and the pip packages (the SDK in editable mode with its test extras).
set -euo pipefail
PYTHON=${PYTHON:-python3}
VENV=${VENV:-.venv}

need_apt=()
if ! "$PYTHON" -c "import venv, ensurepip" >/dev/null 2>&1; then need_apt+=(python3-venv); fi
# Mitsuba's LLVM variants crash with Debian 12's default LLVM 15; LLVM 19 works (tools/relight_tools).
if [ ! -e /usr/lib/x86_64-linux-gnu/libLLVM.so.19.1 ] && command -v apt-get >/dev/null; then need_apt+=(libllvm19); fi
if [ ${#need_apt[@]} -gt 0 ]; then
  if [ "$(id -u)" = 0 ]; then
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${need_apt[@]}"
  else
    sudo apt-get update -qq && sudo DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${need_apt[@]}"
  fi
fi
[ -x "$VENV/bin/python" ] || "$PYTHON" -m venv "$VENV"
"$VENV/bin/python" -m pip install -q --upgrade pip
"$VENV/bin/python" -m pip install -q -e ".[all]"
"$VENV/bin/python" -c "import relight, pxr, OpenEXR, OpenImageIO; print('relight', relight.__version__, 'ready')"
