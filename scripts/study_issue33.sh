#!/bin/bash
# The sweeps of issue 33's study, in the order they ran (every sweep skips finished cells, so running
# this again resumes where it stopped). Run it from a git worktree (docs/limits.md says why), on a data
# directory that imported docs/runs/headroom-store.jsonl.gz; SIMPLER_WARM=1 adds the simpler-pick cells.
set -u
cd "$(dirname "$0")/.."
H="${PYTHON:-.venv/bin/python} -m harness.cli"
W="--workers ${WORKERS:-2}"
$H sweep --preset headroom --suites dmc-reacher --seeds 3 $W
MM="--preset many-model --suites dmc-reacher --backbones openvla"
ROWS="openvla Zero-shot,openvla-FT,State-Pseudo,LAM-Pseudo,SemiVLA-openvla,LARA-style Align,IDM-Pseudo,FixMatch-VLA,PseudoAction-VLA,MeanTeacher-VLA"
KEY="State-Pseudo,LAM-Pseudo,SemiVLA-openvla,LARA-style Align"
SP="--preset many-model --suites simpler-pick --backbones openvla --set suite.shift=warm"
SPROWS="openvla Zero-shot,openvla-FT,State-Pseudo,LAM-Pseudo,SemiVLA-openvla"
[ "${SIMPLER_WARM:-0}" = 1 ] && $H sweep --preset headroom --suites simpler-pick --seeds 3 $W
$H sweep $MM --rows "$ROWS" --seeds 1 --set suite.shift=warm $W
[ "${SIMPLER_WARM:-0}" = 1 ] && $H sweep $SP --rows "$SPROWS" --seeds 1 $W
# The rows the paper's claim rests on get their 3 seeds first; the cold reruns and the rest follow.
WARMKEY="openvla Zero-shot,openvla-FT,SemiVLA-openvla,LAM-Pseudo,State-Pseudo,FixMatch-VLA"
$H sweep $MM --rows "$WARMKEY" --seeds 3 --set suite.shift=warm $W
$H sweep $MM --rows "$KEY" --seeds 1 $W
$H sweep $MM --rows "$ROWS" --seeds 3 --set suite.shift=warm $W
[ "${SIMPLER_WARM:-0}" = 1 ] && $H sweep $SP --rows "$SPROWS" --seeds 3 $W
$H sweep $MM --rows "$KEY" --seeds 3 $W
$H sweep --preset ablation-components --suites dmc-reacher --backbones openvla --seeds 3 --set suite.shift=warm $W
# The manipulation warm recipe, chosen on validation states (seed 0, supervised): simpler-pick's warm
# cells at 3000 steps gave full - low 12 < 15 on the evaluation states; 6000 steps against 3000, both
# on the validation states. --resume picks up a run an earlier session left unfinished.
# (6000 steps: 76.0 / 68.0, 3000: 72.0 / 54.0: more steps narrow the gap.) Then fewer labels at 3000 steps
# (0.04: 66.0, within the noise of both).
if [ "${SIMPLER_RECIPE:-0}" = 1 ]; then
  for steps in 6000 3000; do
    for r in 1.0 0.1; do
      $H run --suite simpler-pick --set suite.shift=warm --method supervised --backbone openvla --label-ratio $r \
        --seed 0 --set train.steps=$steps --set eval.split=val --resume
    done
  done
  $H run --suite simpler-pick --set suite.shift=warm --method supervised --backbone openvla --label-ratio 0.04 \
    --seed 0 --set eval.split=val --resume
fi
# The warm manipulation study (libero-spatial: a 4-degree turn and 750 steps, chosen on validation
# states, docs/headroom.md): its headroom, then the five rows. State-Pseudo is the standardised row
# (method.standardize, 2026-12-24); its raw-state v1 ("State-Pseudo (v1: raw state)") scored 0%.
LB="--preset many-model --suites libero-spatial --backbones openvla --set suite.shift=warm"
$H sweep --preset headroom --suites libero-spatial --seeds 3 $W
$H sweep $LB --rows "openvla-FT,SemiVLA-openvla,State-Pseudo,LAM-Pseudo,LARA-style Align" --seeds 3 $W
# dm-control's standardised State-Pseudo rows, warm and cold (the tables' v1 rows keep their keys).
$H sweep $MM --rows "openvla-FT,State-Pseudo" --seeds 3 --set suite.shift=warm $W
$H sweep $MM --rows "openvla-FT,State-Pseudo" --seeds 3 $W
# 2026-12-24 (sixth session): the 4.5-degree warm libero recipe on evaluation states (the candidate for
# verdict yes), issue 37's fused-AdamW numerics cells, State-Pseudo at the running-statistics default, and
# the standardised latent models; then the warm libero study at 4.5 degrees.
$H sweep --preset headroom --suites libero-spatial --seeds 3 --set suite.shift=warm --set suite.target_turn=4.5 $W
$H sweep --preset headroom --suites dmc-reacher --seeds 3 --set train.optimizer_impl=fused --set suite.shift=cold $W
$H sweep $MM --rows "openvla-FT,State-Pseudo" --seeds 3 --set suite.shift=warm $W
$H sweep $MM --rows "openvla-FT,State-Pseudo" --seeds 3 $W
$H sweep $MM --rows "LAM-Pseudo (standardised),LARA-style Align (standardised)" --seeds 3 --set suite.shift=warm $W
LB45="$LB --set suite.target_turn=4.5"
LROWS="SemiVLA-openvla,State-Pseudo,LAM-Pseudo,LAM-Pseudo (standardised),LARA-style Align (standardised)"
$H sweep $LB45 --rows "$LROWS" --seeds 1 $W
$H sweep $LB45 --rows "$LROWS" --seeds 3 $W
