#!/usr/bin/env bash
# Lists dependencies a crate declares but no source file of it names (`name::`, `use name`, or
# `"name"` as in `#[serde(with = "serde_bytes")]`),
# and exits 1 if there is any: CI keeps unused dependencies from coming back. A crate that is
# used only for its side effects would need an entry in ALLOWED.
set -euo pipefail
cd "$(dirname "$0")/.."
ALLOWED=""
unused=0
for manifest in */Cargo.toml; do
    crate=$(dirname "$manifest")
    # Names in [dependencies] and [dev-dependencies] (dev ones are checked against tests too).
    for section in dependencies dev-dependencies; do
        names=$(awk -v s="[$section]" '$0 == s {on = 1; next} /^\[/ {on = 0} on && /^[a-zA-Z0-9_-]+ *=/ {print $1}' "$manifest")
        for name in $names; do
            ident=${name//-/_}
            case " $ALLOWED " in *" $crate/$name "*) continue ;; esac
            places="$crate/src"
            # The tests crate's own dependencies serve its tests.
            if [ "$section" = dev-dependencies ] || [ "$crate" = tests ]; then
                places="$crate/src $crate/tests $crate/benches $crate/examples"
            fi
            # shellcheck disable=SC2086
            if ! grep -rqE "\b$ident::|use $ident\b|extern crate $ident\b|\"$ident\"" $places 2>/dev/null; then
                echo "$crate: $section $name is not used"
                unused=1
            fi
        done
    done
done
exit $unused
