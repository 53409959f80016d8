#!/usr/bin/env bash
# Install icedrift into .venv and run the seed-case forecast, writing every product.
set -euo pipefail
cd "$(dirname "$0")/.."
# skipped when .venv already holds this install (scripts/install.sh)
source scripts/install.sh ""
# An editable install leaves the product's own modules uncompiled; compile them once, as a
# regular install does, so that no run pays for it (PYTHONDONTWRITEBYTECODE would otherwise
# make every run recompile about 90 modules, 0.2-0.4 s; docs/bench/seed-end-to-end.md).
.venv/bin/python -m compileall -q solver forecast service
exec .venv/bin/icedrift run samples/liaodong_1999/scene.toml --out runs/liaodong-1999 "$@"
