#!/usr/bin/env bash
# Rebuild the Modelica Reference FMUs the tests use (tests/data/reference_fmus/).
#
# Usage: scripts/build_reference_fmus.sh SOURCE [COMMIT]
#   SOURCE: a clone or bare mirror of https://github.com/modelica/Reference-FMUs
#   COMMIT: the commit to build (default: the one in tests/data/reference_fmus/PROVENANCE)
#
# Builds the FMI 2 and FMI 3 sets with cmake in a scratch folder and copies the FMUs
# listed in FMUS_2 and FMUS_3 into tests/data/reference_fmus/fmi2 and fmi3, with the
# LICENSE and a PROVENANCE file (commit, compiler, cmake, date). CI cannot fetch, so the
# built binaries are committed; this script is how they were made.
#
# Environment (for builds that are not the committed set, e.g. benchmarks/peer_libcosim.py):
#   OUT     the folder to fill instead of tests/data/reference_fmus
#   FMUS_2  the FMI 2 FMUs to build (default: Feedthrough Stair); FMUS_3 the FMI 3 ones;
#           an empty list skips that FMI version
set -euo pipefail

here=$(cd "$(dirname "$0")/.." && pwd)
out=${OUT:-$here/tests/data/reference_fmus}
src=${1:?"usage: $0 SOURCE [COMMIT] (a clone or mirror of modelica/Reference-FMUs)"}
commit=${2:-$(sed -n 's/^commit: //p' "$out/PROVENANCE" 2>/dev/null || true)}
commit=${commit:-HEAD}
FMUS_2=${FMUS_2-"Feedthrough Stair"}
FMUS_3=${FMUS_3-"Feedthrough Stair"}

scratch=$(mktemp -d)
trap 'rm -rf "$scratch"' EXIT
if git --git-dir="$src" rev-parse --git-dir >/dev/null 2>&1; then gd=$src; else gd=$src/.git; fi
commit=$(git --git-dir="$gd" rev-parse "$commit^{commit}")
mkdir "$scratch/src"
git --git-dir="$gd" archive "$commit" | tar -x -C "$scratch/src"

for v in 2 3; do
  fmus=FMUS_$v
  [ -n "${!fmus}" ] || continue
  cmake -S "$scratch/src" -B "$scratch/build$v" -DFMI_VERSION=$v -DCMAKE_BUILD_TYPE=Release >/dev/null
  # one target per FMU: some others (Resource) do not build with -Werror on newer gcc
  cmake --build "$scratch/build$v" --target ${!fmus} >/dev/null
  mkdir -p "$out/fmi$v"
  for m in ${!fmus}; do cp "$scratch/build$v/fmus/$m.fmu" "$out/fmi$v/$m.fmu"; done
done
cp "$scratch/src/LICENSE.txt" "$out/LICENSE.txt"
{
  echo "source: https://github.com/modelica/Reference-FMUs"
  echo "commit: $commit"
  echo "built: $(date -u +%Y-%m-%dT%H:%M:%SZ) on $(uname -m)-$(uname -s | tr A-Z a-z)"
  echo "compiler: $(${CC:-cc} --version | head -1)"
  echo "cmake: $(cmake --version | head -1)"
  echo "options: -DFMI_VERSION=2|3 -DCMAKE_BUILD_TYPE=Release"
  echo "fmi2: $FMUS_2"
  echo "fmi3: $FMUS_3"
  echo "license: 2-Clause BSD (LICENSE.txt)"
} >"$out/PROVENANCE"
(cd "$out" && sha256sum $(for v in 2 3; do f=FMUS_$v; for m in ${!f}; do echo fmi$v/$m.fmu; done; done) >SHA256SUMS)
echo "built into $out"
