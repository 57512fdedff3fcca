#!/usr/bin/env bash
# Installs Mesa's lavapipe (software Vulkan) when no Vulkan driver of Mesa 24 or later is present.
#
# On Debian 12 the stock mesa-vulkan-drivers is Mesa 22.3, whose lavapipe scalarises every
# storage-buffer access (5-8x slower on memory-bound kernels), so Mesa 25 is taken from
# bookworm-backports. The archive address is read from the machine's own apt sources.
set -euo pipefail

have_recent_mesa() {
    local v
    v=$(dpkg-query -W -f='${Version}' mesa-vulkan-drivers 2>/dev/null || true)
    [ -n "$v" ] || return 1
    local major=${v%%.*}
    major=${major#*:}
    [ "$major" -ge 24 ] 2>/dev/null
}

if have_recent_mesa && dpkg-query -W libvulkan1 >/dev/null 2>&1; then
    echo "lavapipe: mesa-vulkan-drivers $(dpkg-query -W -f='${Version}' mesa-vulkan-drivers) already installed"
    exit 0
fi

if ! command -v apt-get >/dev/null 2>&1; then
    echo "lavapipe: no apt-get here; install Mesa >= 24 Vulkan drivers (lavapipe) and the Vulkan loader with your package manager" >&2
    exit 1
fi

SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi

codename=$(. /etc/os-release && echo "${VERSION_CODENAME:-}")
extra=()
if [ "$codename" = "bookworm" ]; then
    src=/etc/apt/sources.list.d/debian.sources
    uri=""
    if [ -f "$src" ]; then
        uri=$(awk '/^URIs:/ {print $2; exit}' "$src")
    fi
    if [ -z "$uri" ] && [ -f /etc/apt/sources.list ]; then
        uri=$(awk '$1=="deb" && $0 !~ /security/ {print $2; exit}' /etc/apt/sources.list)
    fi
    if [ -z "$uri" ]; then
        echo "lavapipe: cannot find the Debian archive address in $src or /etc/apt/sources.list" >&2
        exit 1
    fi
    if ! grep -rqs 'bookworm-backports' /etc/apt/sources.list /etc/apt/sources.list.d/; then
        echo "lavapipe: adding bookworm-backports from $uri"
        printf 'Types: deb\nURIs: %s\nSuites: bookworm-backports\nComponents: main\nSigned-By: /usr/share/keyrings/debian-archive-keyring.gpg\n' "$uri" |
            $SUDO tee /etc/apt/sources.list.d/bookworm-backports.sources >/dev/null
    fi
    extra=(-t bookworm-backports)
fi

$SUDO apt-get update -q
DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -q "${extra[@]}" mesa-vulkan-drivers libvulkan1
echo "lavapipe: installed mesa-vulkan-drivers $(dpkg-query -W -f='${Version}' mesa-vulkan-drivers)"
