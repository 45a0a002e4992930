#!/usr/bin/env bash
# mypy over core/, service/ and worker/ as the installed package sees them (dockanywhere.core, ...service, ...worker).
# The folders are mapped to dockanywhere.* only by the editable install's import hook, which mypy does not
# read: a temporary tree of links gives it the same package layout.
set -euo pipefail
cd "$(dirname "$0")/.."
root=$(mktemp -d)
trap 'rm -rf "$root"' EXIT
mkdir "$root/dockanywhere"
for d in core service worker; do ln -s "$PWD/$d" "$root/dockanywhere/$d"; done
printf '"""The package root, for the type checker."""\n' > "$root/dockanywhere/__init__.py"
MYPYPATH="$root" .venv/bin/mypy --config-file pyproject.toml -p dockanywhere.core -p dockanywhere.service -p dockanywhere.worker "$@" \
    2>&1 | sed -E "s#^[^ ]*/dockanywhere/((core|service|worker)/)#\1#"
exit "${PIPESTATUS[0]}"
