#!/usr/bin/env bash
# Create .venv and install icedrift into it, editable, with the extras given as $1 (a comma
# list such as "test,distributed", or empty). Sourced by the README's two commands.
#
# The install is skipped when .venv already holds it: the stamp file records the sha256 of
# pyproject.toml with the Python version (line 1) and the extras installed (line 2), and is
# written only after pip has finished, so an interrupted or failed install is redone on the
# next run, and so is any install after pyproject.toml changes.
set -euo pipefail
_want_extras="${1:-}"
_stamp=".venv/.icedrift-install"
_key="$(sha256sum pyproject.toml | cut -d' ' -f1) python $(python3 -c 'import sys; print(sys.version.split()[0])')"
_have_extras=""
if [ -x .venv/bin/python ] && [ -f "$_stamp" ] && [ "$(sed -n 1p "$_stamp")" = "$_key" ]; then
    _have_extras="$(sed -n 2p "$_stamp")"
    _missing=""
    for _e in ${_want_extras//,/ }; do
        case ",$_have_extras," in *",$_e,"*) ;; *) _missing="$_missing $_e" ;; esac
    done
    if [ -z "$_missing" ]; then
        return 0 2>/dev/null || exit 0
    fi
fi
# the extras already installed stay installed
_all_extras="$(printf '%s\n' ${_have_extras//,/ } ${_want_extras//,/ } | sort -u | paste -sd, -)"
_spec="."
if [ -n "$_all_extras" ]; then _spec=".[$_all_extras]"; fi
rm -f "$_stamp"
python3 -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
.venv/bin/python -m pip install -q -e "$_spec"
printf '%s\n%s\n' "$_key" "$_all_extras" > "$_stamp"
