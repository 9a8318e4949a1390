#!/bin/bash
# The closed-loop table of docs/identification.md: presets and re-tuned controllers on
# Table 1, the fitted plant and the truth, 5 noise seeds each. Expects the files of the
# commands in docs/identification.md under /tmp/pay2 (fit/fitted.toml, tune/*.toml).
cd "$(dirname "$0")/.." || exit 1
R=/tmp/pay2/runs; mkdir -p $R
plant_of() { case $1 in table1) echo "";; fitted) sed -n '/^\[plant\]/,$p' /tmp/pay2/fit/fitted.toml;; truth) sed -n '/^\[plant\]/,$p' tests/data/perturbed_truth.toml;; esac; }
ctrl_of() { case $1 in preset) sed -n '/^\[/,$p' controller/presets/sim-sps15-$2.toml;; retuned) awk '/^\[plant\]/{skip=1} /^\[/{if($0!="[plant]")skip=0} !skip' /tmp/pay2/tune/$2.toml | sed -n '/^\[/,$p';; esac; }
for combo in preset:table1 preset:fitted preset:truth retuned:fitted retuned:truth; do
  g=${combo%%:*}; p=${combo##*:}
  for c in smc3 dvmpc1 dvmpc2; do
    f=$R/$g-$p-$c.toml
    ctrl_of $g $c > $f; echo >> $f; plant_of $p >> $f
    for s in 0 1 2 3 4; do
      pneumatic-servo run --controller $c --params $f --backend inprocess --noise on --seed $s --out $R/$g-$p-$c-$s > $R/$g-$p-$c-$s.txt 2>&1 || echo "FAIL $g $p $c $s"
    done
  done
done
python - <<'PY'
import json, numpy as np
R="/tmp/pay2/runs"
for combo in ["preset:table1","preset:fitted","preset:truth","retuned:fitted","retuned:truth"]:
    g,p = combo.split(":")
    row=[]
    for c in ["smc3","dvmpc1","dvmpc2"]:
        m=[json.load(open(f"{R}/{g}-{p}-{c}-{s}/metrics.json")) for s in range(5)]
        itae=np.mean([x["itae"] for x in m]); sps=np.mean([x["sps"] for x in m]); rmse=np.mean([x["rmse"] for x in m])
        row.append(f"{c} ITAE {itae:.3f} SPS {sps:.2f} RMSE {rmse:.1f}")
    print(f"{g:8s} on {p:7s}: " + " | ".join(row))
PY
