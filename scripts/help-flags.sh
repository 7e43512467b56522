#!/bin/bash
# Prints, for every subcommand of binary $1 (e.g. target/debug/embodirsi), its path and the
# sorted flags its --help lists: diff two builds' output to see that no flag was lost.
bin=$1
walk() {
  local path="$1"
  local help; help=$($bin $path --help 2>&1)
  echo "== $path"
  echo "$help" | grep -oE '^\s+(-[a-zA-Z], )?--[a-z0-9-]+' | sed 's/^ *//' | sort
  local subs; subs=$(echo "$help" | awk '/^Commands:/{f=1;next} /^$/{f=0} f{print $1}' | grep -v '^help$')
  for s in $subs; do walk "$path $s"; done
}
walk ""
