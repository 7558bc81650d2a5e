#!/usr/bin/env bash
# Rust (rapier) env stepping vs the MuJoCo peer (bench/mujoco_env.py), same step count.
#
#   bench/side_by_side.sh [STEPS]            # default 20000 env steps (per env)
#
# Environment overrides:
#   CWYC_BIN     the cwyc binary            (default target/release/cwyc)
#   PYTHON       python with mujoco+numpy   (default bench/.venv/bin/python)
#   INTEGRATORS  MuJoCo integrators to run  (default "rk4 euler"; also implicitfast)
#   PIN=1        pass --pin to mujoco_env.py (worker w on CPU w)
#
# Expects `cwyc bench env --steps N --json` to print JSON lines such as
#   {"engine": "rapier", "envs": 1, "threads": 1, "env_steps_per_s": 412345.0}
#   {"engine": "rapier", "envs": 5, "threads": 2, "env_steps_per_s": ...}
# (other lines are ignored). A missing binary is reported and the MuJoCo side still runs.
# Prints ratio = env_steps_per_s(rust) / env_steps_per_s(mujoco) for 1 env on 1 core and
# 5 envs on 2 workers/threads. Run it on a quiet machine: both sides are CPU-bound.
set -euo pipefail

STEPS="${1:-20000}"
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
PY="${PYTHON:-$ROOT/bench/.venv/bin/python}"
CWYC="${CWYC_BIN:-$ROOT/target/release/cwyc}"
INTEGRATORS="${INTEGRATORS:-rk4 euler}"
PINARG=()
[[ "${PIN:-0}" == 1 ]] && PINARG=(--pin)

if [[ ! -x "$PY" ]]; then
  echo "error: $PY not found; create the venv first:" >&2
  echo "  python3 -m venv bench/.venv && bench/.venv/bin/pip install -r bench/requirements.txt" >&2
  exit 1
fi

TMP="$(mktemp -d)"
trap 'rm -rf "$TMP"' EXIT
: > "$TMP/rust.jsonl"
: > "$TMP/mujoco.jsonl"

if [[ -x "$CWYC" ]]; then
  echo "== rust: $CWYC bench env --steps $STEPS --json" >&2
  if ! "$CWYC" bench env --steps "$STEPS" --json > "$TMP/rust.out"; then
    echo "warning: '$CWYC bench env' failed (exit $?); rust column left empty" >&2
  fi
  grep '^{' "$TMP/rust.out" > "$TMP/rust.jsonl" || true
else
  echo "note: $CWYC not found (build it: cargo build --release -p cwyc-cli);" \
       "rust column left empty, MuJoCo still measured" >&2
fi

for integ in $INTEGRATORS; do
  for cfg in "1 1" "5 2"; do
    set -- $cfg
    echo "== mujoco: --steps $STEPS --envs $1 --workers $2 --integrator $integ" >&2
    "$PY" "$ROOT/bench/mujoco_env.py" --steps "$STEPS" --envs "$1" --workers "$2" \
      --integrator "$integ" "${PINARG[@]}" --json >> "$TMP/mujoco.jsonl"
  done
done

"$PY" - "$TMP/rust.jsonl" "$TMP/mujoco.jsonl" "$STEPS" <<'EOF'
import json, sys
rust_path, mj_path, steps = sys.argv[1], sys.argv[2], sys.argv[3]
def load(p):
    out = []
    for line in open(p):
        try:
            out.append(json.loads(line))
        except ValueError:
            pass
    return out
rust = {}
for r in load(rust_path):
    if r.get("engine", "rapier") == "rapier" and "env_steps_per_s" in r:
        rust[(int(r["envs"]), int(r.get("threads", r.get("workers", 1))))] = float(r["env_steps_per_s"])
mj = {}
for r in load(mj_path):
    mj[(r["integrator"], int(r["envs"]), int(r["workers"]))] = float(r["env_steps_per_s"])
integs = sorted({k[0] for k in mj}, key=lambda s: ["rk4", "euler", "implicitfast"].index(s))
print(f"env steps/s, {steps} env steps per env; ratio = rust / mujoco")
hdr = f"{'config':<22}{'rust':>12}"
for i in integs:
    hdr += f"{'mujoco ' + i:>16}{'ratio':>9}"
print(hdr)
for envs, par, label in ((1, 1, "1 env / 1 core"), (5, 2, "5 envs / 2 workers")):
    rv = rust.get((envs, par))
    row = f"{label:<22}{(f'{rv:,.0f}' if rv else 'n/a'):>12}"
    for i in integs:
        mv = mj.get((i, envs, par))
        row += f"{(f'{mv:,.0f}' if mv else 'n/a'):>16}"
        row += f"{(f'{rv / mv:.1f}x' if rv and mv else 'n/a'):>9}"
    print(row)
for envs, par in ((1, 1), (5, 2)):
    for i in integs:
        rv, mv = rust.get((envs, par)), mj.get((i, envs, par))
        print(json.dumps({"compare": "env_steps_per_s", "envs": envs, "workers": par,
                          "integrator": i, "rust": rv, "mujoco": mv,
                          "ratio": round(rv / mv, 3) if rv and mv else None}))
EOF
