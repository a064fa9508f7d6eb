#!/usr/bin/env bash
# One-shot set-up of a fresh machine: apt packages, .venv with Python 3.12, the project (editable)
# and its LeRobot plugins. Idempotent: a finished set-up is recorded in .venv/.setup-done and
# redone only when a pyproject file is newer than that stamp.
set -euo pipefail
cd "$(dirname "$0")/.."

stamp=.venv/.setup-done
if [ -f "$stamp" ] && [ -z "$(find pyproject.toml policies envs -name pyproject.toml -newer "$stamp" 2>/dev/null)" ] \
   && [ pyproject.toml -ot "$stamp" ]; then
  exit 0
fi

# EGL/Mesa for headless MuJoCo rendering; FFmpeg 5 shared libraries so torchcodec loads
# (without them LeRobot falls back to the slower PyAV decoder).
apt_pkgs=(libegl1 libgl1 libegl-mesa0 libgles2 libosmesa6
          libavutil57 libavcodec59 libavformat59 libavdevice59 libavfilter8 libswscale6 libswresample4)
missing=()
for p in "${apt_pkgs[@]}"; do dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p"); done
if [ ${#missing[@]} -gt 0 ]; then
  sudo_cmd=""; [ "$(id -u)" -ne 0 ] && sudo_cmd="sudo"
  echo "[setup] apt-get install ${missing[*]}"
  $sudo_cmd apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo_cmd apt-get install -y -qq "${missing[@]}" >/dev/null
fi

find_python312() {
  for c in python3.12 "$HOME"/.pyenv/versions/3.12*/bin/python3.12 /usr/local/bin/python3.12 /usr/bin/python3.12; do
    if command -v "$c" >/dev/null 2>&1 && "$c" -c 'import sys; assert sys.version_info[:2] == (3, 12)' 2>/dev/null; then
      command -v "$c"; return 0
    fi
  done
  return 1
}

if [ ! -x .venv/bin/python ]; then
  py=$(find_python312) || { echo "[setup] python3.12 not found (LeRobot 0.6 needs Python >= 3.12)" >&2; exit 1; }
  echo "[setup] creating .venv with $py"
  "$py" -m venv .venv
fi
.venv/bin/python -m pip install -q --upgrade pip
echo "[setup] installing progressor-lerobot and its plugins (first time: a few minutes)"
plugins=()
for d in policies envs; do [ -f "$d/pyproject.toml" ] && plugins+=(-e "$d"); done
.venv/bin/python -m pip install -q -e ".[test]" "${plugins[@]}"
touch "$stamp"
echo "[setup] done"
