#!/usr/bin/env bash
# Print the path of a Python interpreter of the given minor version (e.g. 3.13), or fail.
# Looks on PATH (python3.13), then in pyenv's versions, then asks pyenv itself.
set -euo pipefail
want="$1"
works() { "$1" -c "import sys; assert sys.version.startswith('$want')" >/dev/null 2>&1; }
if command -v "python$want" >/dev/null 2>&1 && works "python$want"; then
  command -v "python$want"; exit 0
fi
root="${PYENV_ROOT:-$HOME/.pyenv}"
for cand in $(ls -d "$root"/versions/"$want"*/bin/python3 2>/dev/null | sort -V -r); do
  if works "$cand"; then echo "$cand"; exit 0; fi
done
if command -v pyenv >/dev/null 2>&1; then
  v=$(pyenv versions --bare 2>/dev/null | grep -E "^$want(\.|$)" | sort -V | tail -1 || true)
  if [ -n "$v" ]; then echo "$root/versions/$v/bin/python3"; exit 0; fi
fi
echo "Python $want not found: install it (e.g. 'pyenv install $want') and retry" >&2
exit 1
