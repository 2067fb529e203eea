#!/usr/bin/env bash
# Are the lower bounds of transformers and peft in pyproject.toml true? Installs those floor
# versions (with the hub/tokenizers versions they resolve to) into a throwaway virtual
# environment that reuses every other package of the current one, then runs the Stage 2 tests
# there (tests/stages/vlm: fine-tune, resume, batched KV-cache decode, swap test) and the
# paper-profile LoRA count. Slow opt-in (not in .ci/run): about 2 min of tests plus the install.
#
#   bench/floors.sh                   # the floors written in pyproject.toml
#   bench/floors.sh 5.0.0 0.17.0      # any other pair (transformers, peft)
#
# The last line is JSON: {"transformers", "peft", "passed", "rc", "seconds"}.
set -euo pipefail
cd "$(dirname "$0")/.."
floor() { python - "$1" <<'EOF'
import re, sys, tomllib
deps = tomllib.load(open("pyproject.toml", "rb"))["project"]["dependencies"]
name = sys.argv[1]
print(next(re.match(rf"{name}>=([\w.]+)", d)[1] for d in deps if d.startswith(name + ">=")))
EOF
}
TF=${1:-$(floor transformers)}
PEFT=${2:-$(floor peft)}
VENV=${FLOORS_VENV:-/tmp/floors-venv}
BASE=$(python -c "import sysconfig; print(sysconfig.get_paths()['purelib'])")

rm -rf "$VENV"
python -m venv "$VENV"
# Everything except the packages under test (and the ones their versions decide) comes from the
# current environment through a directory of links, so torch is not downloaded again.
SHARED="$VENV/shared-site"
mkdir -p "$SHARED"
for p in "$BASE"/*; do
  n=$(basename "$p" | tr 'A-Z-' 'a-z_')   # a package dir or its dist-info, normalised
  case "$n" in
    transformers|transformers_*|peft|peft_*|tokenizers|tokenizers_*|huggingface_hub|\
    huggingface_hub_*|kernels|kernels_*|*.pth|__editable__*) continue ;;
  esac
  ln -s "$p" "$SHARED/"
done
echo "$SHARED" > "$("$VENV/bin/python" -c "import sysconfig; print(sysconfig.get_paths()['purelib'])")/shared.pth"
"$VENV/bin/pip" install -q "transformers==$TF" "peft==$PEFT" 2>&1 | grep -v "^WARNING: Location" || true
"$VENV/bin/python" -c "import transformers, peft; print('floors:', transformers.__version__, peft.__version__)"

start=$(date +%s)
set +e
PYTHONPATH=$PWD PIPELINE_PROGRESS=0 "$VENV/bin/python" -m pytest -q -p no:cacheprovider \
  tests/stages/vlm "tests/pipeline/test_paper_profile.py::test_lora_rank_16_on_language_q_k_of_all_36_layers_is_3_7m" \
  2>&1 | grep -v "Loading weights\|Writing model shards" | tail -15
rc=${PIPESTATUS[0]}
set -e
echo "{\"transformers\": \"$TF\", \"peft\": \"$PEFT\", \"passed\": $([ "$rc" -eq 0 ] && echo true || echo false), \"rc\": $rc, \"seconds\": $(( $(date +%s) - start ))}"
exit "$rc"
