#!/usr/bin/env bash
# Installs the Debian 12 packages vkphong needs when any is missing (sourced by the other scripts).
# lavapipe (mesa-vulkan-drivers) is the Vulkan device on machines without a GPU; the validation layers
# are on in every GPU test; spirv-tools provides spirv-val for the SPIR-V test; fonts-dejavu-core is the
# font of the tradeoff plot (and of criterion's report plots).
vkphong_packages="mesa-vulkan-drivers libvulkan1 libvulkan-dev vulkan-tools vulkan-validationlayers spirv-tools fonts-dejavu-core"
missing=""
for p in $vkphong_packages; do
    dpkg -s "$p" >/dev/null 2>&1 || missing="$missing $p"
done
if [ -n "$missing" ]; then
    echo "installing:$missing"
    SUDO=""
    [ "$(id -u)" = 0 ] || SUDO="sudo"
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends $missing >/dev/null
fi
if ! command -v cargo >/dev/null 2>&1; then
    echo "cargo is not installed: install Rust from https://rustup.rs" >&2
    exit 1
fi
