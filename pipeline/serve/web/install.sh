#!/usr/bin/env bash
# Install steps of the forecast service's web map, called by `make install`:
#   install.sh vendor    npm ci (Leaflet, pinned in package-lock.json) and copy leaflet's dist/ into vendor/
#   install.sh chromium  Debian's chromium for the browser test and the screenshot script (apt-get when root)
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"

apt_install() {  # apt_install PKG...: installs as root, else says what to run and returns 1
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "$@" >/dev/null
  else
    echo "web map install: missing $* - install it as root (apt-get install -y $*) and rerun make install" >&2
    return 1
  fi
}

vendor() {
  command -v npm >/dev/null 2>&1 || apt_install nodejs npm
  (cd "$here" && npm ci --no-audit --no-fund --loglevel=error)
  rm -rf "$here/vendor"
  mkdir -p "$here/vendor"
  cp -R "$here/node_modules/leaflet/dist/leaflet.js" "$here/node_modules/leaflet/dist/leaflet.css" \
        "$here/node_modules/leaflet/dist/images" "$here/vendor/"
  touch "$here/vendor/.installed"
}

install_chromium() {
  # type -P: the executable on PATH only (a shell function of that name must not pass for it)
  if ! type -P chromium >/dev/null 2>&1; then
    # Not fatal here: the Python side still installs; the browser test fails naming this step.
    apt_install chromium || echo "web map install: the browser test needs /usr/bin/chromium" >&2
  fi
}

case "${1:-}" in
  vendor) vendor ;;
  chromium) install_chromium ;;
  *) echo "usage: $0 vendor|chromium" >&2; exit 2 ;;
esac
