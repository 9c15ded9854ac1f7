#!/usr/bin/env bash
# Regenerates docs/data_contact_sheet.png (SURREAL-like train preset) and
# docs/data_contact_sheet_studio.png (studio preset) from small synthetic datasets.
# The committed pictures were additionally palette-quantised (256 colours) to keep them small.
set -euo pipefail
cd "$(dirname "$0")/.."
out="${TMPDIR:-/tmp}/mocap-contact-sheets"
rm -rf "$out"
cargo run --release -p mocap-data --example generate_dataset -- \
    --out "$out/train" --preset surreal_train --count 4 --frames 45 --seed 3 --threads 2
cargo run --release -p mocap-data --example generate_dataset -- \
    --out "$out/studio" --preset studio --count 2 --frames 45 --seed 3 --threads 2
cp "$out/train/contact_sheet.png" docs/data_contact_sheet.png
cp "$out/studio/contact_sheet.png" docs/data_contact_sheet_studio.png
echo "wrote docs/data_contact_sheet.png and docs/data_contact_sheet_studio.png"
