#!/usr/bin/env bash
# Create/update the project's virtualenv (.venv) and the Debian packages for headless rendering.
# Fast when everything is already installed: pip only runs when pyproject.toml/constraints.txt change.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=${GEOPROP_VENV:-.venv}
PY=${PYTHON:-python3}
EXTRAS=${GEOPROP_EXTRAS:-vision,sim,metaworld,policy,lerobot,notebooks,bench,dev}

need_deb=()
for pkg in libegl1 libegl-mesa0 libgl1-mesa-dri libopengl0 libosmesa6; do
  dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" || need_deb+=("$pkg")
done
if [ ${#need_deb[@]} -gt 0 ]; then
  echo "[setup] installing Debian packages for headless MuJoCo rendering: ${need_deb[*]}"
  SUDO=""; [ "$(id -u)" -eq 0 ] || SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${need_deb[@]}"
fi

[ -x "$VENV/bin/python" ] || { echo "[setup] creating $VENV"; "$PY" -m venv "$VENV"; }
stamp="$VENV/.geoprop-installed"
want=$(cat pyproject.toml constraints.txt lerobot_policy_geoprop/pyproject.toml | sha256sum | cut -d' ' -f1)-$EXTRAS
# With the lerobot extra, the LeRobot policy plugin (its own small distribution) comes along.
plugin=()
case ",$EXTRAS," in *,lerobot,*) plugin=(-e ./lerobot_policy_geoprop) ;; esac
if [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
  echo "[setup] installing python packages (extras: $EXTRAS)"
  # No wheel cache: torch's CUDA libraries alone are several GB, and the venv already holds them
  # unpacked (a cache would double the disk the set-up needs; CI once ran out of space here).
  "$VENV/bin/python" -m pip install -q --no-cache-dir --upgrade pip
  "$VENV/bin/python" -m pip install -q --no-cache-dir -c constraints.txt -e ".[$EXTRAS]" "${plugin[@]}"
  echo "$want" > "$stamp"
fi
