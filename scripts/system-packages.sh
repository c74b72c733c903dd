#!/bin/sh
# Installs (as root) or names (otherwise) the system packages of system-packages.txt that a
# target needs: `scripts/system-packages.sh demo` or `scripts/system-packages.sh test`.
# Exit 0 when all are installed; exit 1, with the exact command to run, when some are missing
# and this is not root. On a system without dpkg it only lists them and carries on.
set -eu
target="${1:-demo}"
list="$(dirname "$0")/../system-packages.txt"
case "$target" in
  demo) wanted=$(awk '!/^#/ && NF >= 2 && $2 == "demo" {print $1}' "$list") ;;
  test) wanted=$(awk '!/^#/ && NF >= 2 && ($2 == "demo" || $2 == "test") {print $1}' "$list") ;;
  *) echo "system-packages.sh: unknown target '$target' (expected demo or test)" >&2; exit 2 ;;
esac
# python3-venv only where the Python that makes the venv ($PYTHON, as in the Makefile) has no
# ensurepip (Debian's own python3); a pyenv or python.org Python brings its own.
python="${PYTHON:-python3}"
if "$python" -c "import ensurepip" >/dev/null 2>&1; then
  wanted=$(echo "$wanted" | grep -vx python3-venv || true)
fi
if ! command -v dpkg-query >/dev/null 2>&1; then
  echo "note: cannot check system packages here (no dpkg); kiip needs the equivalents of:" \
    $wanted >&2
  exit 0
fi
missing=""
for p in $wanted; do
  status=$(dpkg-query -W -f='${Status}' "$p" 2>/dev/null || true)
  case "$status" in *" installed") ;; *) missing="$missing $p" ;; esac
done
[ -z "$missing" ] && exit 0
if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
  echo "installing system packages:$missing" >&2
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  # shellcheck disable=SC2086
  apt-get install -y -qq --no-install-recommends $missing >/dev/null
  exit 0
fi
echo "make $target needs these system packages, which are not installed:$missing" >&2
echo "install them, then run make $target again:" >&2
echo "  sudo apt-get install -y --no-install-recommends$missing" >&2
exit 1
