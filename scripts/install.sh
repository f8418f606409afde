#!/usr/bin/env bash
# One-command set-up of nrp on a fresh Debian/Ubuntu machine:
#   system packages (SWI-Prolog with semweb/plunit, and swi-prolog-nox for library(editline):
#   line editing and history in `nrp console`; OSMesa for offscreen rendering, Java for HermiT)
#   then a virtualenv in .venv with the pinned Python packages and nrp itself (editable).
set -euo pipefail
cd "$(dirname "$0")/.."

APT_PACKAGES=(swi-prolog-core swi-prolog-core-packages swi-prolog-nox libosmesa6)
command -v java >/dev/null 2>&1 || APT_PACKAGES+=(default-jre-headless)
missing=()
for p in "${APT_PACKAGES[@]}"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if ((${#missing[@]})); then
    SUDO=""; [ "$(id -u)" -eq 0 ] || SUDO="sudo"
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
fi

PYTHON="${PYTHON:-python3}"
[ -x .venv/bin/python ] || "$PYTHON" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
.venv/bin/python -m pip install -q -e '.[test,ray]'     # the tests run Ray clusters too
echo "nrp installed: activate with 'source .venv/bin/activate' or call .venv/bin/nrp"
