#!/usr/bin/env bash
# Re-measures every recorded figure of docs/RESULTS.md and models/README.md, then regenerates
# them: `scripts/results.sh [GROUP...]` (groups: data parity accuracy authors10 box sizes
# speed scenes firmware mainjob control; default: all, about 90 minutes on 2 cores; firmware
# needs qemu-system-arm, arm-none-eabi-size and the thumbv7em-none-eabihf target). Each measurement is `propnet record NAME -- COMMAND`, which saves
# the command, its JSON output, the date, the commit and the machine as results/NAME.json.
# Needs the reference data at ../shared/reference (or $PROPNET_REFERENCE).
set -euo pipefail
cd "$(dirname "$0")/.."
REF="${PROPNET_REFERENCE:-../shared/reference}"
A="$REF/authors"
D="$REF/datasets"
cargo build --release -q -p propnet-train --bin propnet
cargo build --release -q -p propnet-firmware-sim
P="${CARGO_TARGET_DIR:-target}/release/propnet"
# Say what else ran on the machine (it moves timings, not results): RESULTS_LOAD="...".
LOAD=()
[ -n "${RESULTS_LOAD:-}" ] && LOAD=(--note "$RESULTS_LOAD")
rec() { "$P" record "$@"; }

data() {
    mkdir -p target/data target/authors
    for s in cradle rope box; do
        "$P" import-authors --scene $s --weights "$A/${s}_weights.safetensors" \
            --stat "$A/${s}_stat.safetensors" --out target/authors/$s.pnb
    done
    "$P" generate --scene cradle --rollouts 200 --seed 2028 --out target/data/cradle_valid2028.safetensors
    "$P" generate --scene cradle --rollouts 1000 --seed 5101 --out target/data/cradle_valid5101.safetensors
    "$P" generate --scene rope --rollouts 200 --seed 7100 --start-from "$D/rope_train.safetensors" \
        --start-skip 760 --out target/data/rope_selstart200.safetensors
    # The rope runs' selection set (from the starts of rope_train 600-699) and the rope
    # models' test set (from the starts of rope_train 760-799), 400 rollouts each.
    "$P" generate --scene rope --rollouts 400 --seed 7602 --start-from "$D/rope_train.safetensors" \
        --start-skip 600 --start-limit 100 --out target/data/rope_val7602.safetensors
    "$P" generate --scene rope --rollouts 400 --seed 7601 --start-from "$D/rope_train.safetensors" \
        --start-skip 760 --start-limit 40 --out target/data/rope_test7601.safetensors
}

parity() {
    for s in cradle rope box; do
        rec parity-$s --note "the authors' checkpoint, imported" -- \
            propnet check-reference --model target/authors/$s.pnb --scene $s --valid-dir "$A" --json
    done
}

accuracy() {
    local gen="our generator (matches the original to 0.02 MSE): held out from every model"
    for m in propnet in mcu; do
        rec accuracy-cradle-$m-gen2028 --note "$gen" -- propnet eval --model models/cradle-$m.pnb \
            --data target/data/cradle_valid2028.safetensors --limit 100 --json
    done
    rec accuracy-cradle-mcu-l2-gen2028 --note "$gen" -- propnet eval --model models/cradle-mcu-l2.pnb \
        --data target/data/cradle_valid2028.safetensors --limit 100 --json
    rec accuracy-cradle-mcu-l2-extra500 --note "original simulator; the test split of the cradle runs: never trained or selected on" -- \
        propnet eval --model models/cradle-mcu-l2.pnb --data "$D/cradle_train_extra.safetensors" --from 500 --json
    rec accuracy-cradle-mcu-l2-gen5101 --note "our generator, seed 5101, 1000 rollouts: how often the model's rollout diverges (the core refuses a non-finite output)" -- \
        propnet eval --model models/cradle-mcu-l2.pnb --data target/data/cradle_valid5101.safetensors --json
    rec accuracy-cradle-mcu-gen5101 --note "our generator, seed 5101, 1000 rollouts: how often the model's rollout diverges (the core refuses a non-finite output)" -- \
        propnet eval --model models/cradle-mcu.pnb --data target/data/cradle_valid5101.safetensors --json
    rec accuracy-cradle-authors-gen2028 --note "$gen" -- propnet eval --model target/authors/cradle.pnb \
        --data target/data/cradle_valid2028.safetensors --limit 100 --json
    rec accuracy-cradle-authors-train66 --note "original simulator; never trained or selected on" -- \
        propnet eval --model target/authors/cradle.pnb --data "$D/cradle_train.safetensors" --from 66 --json
    rec accuracy-cradle-propnet-extra500 --note "original simulator; the test split of the cradle runs: never trained or selected on" -- \
        propnet eval --model models/cradle-propnet.pnb --data "$D/cradle_train_extra.safetensors" --from 500 --json
    rec accuracy-cradle-mcu-extra500 --note "original simulator; the test split of the cradle runs: never trained or selected on" -- \
        propnet eval --model models/cradle-mcu.pnb --data "$D/cradle_train_extra.safetensors" --from 500 --json
    rec accuracy-cradle-authors-extra500 --note "original simulator; the test split of the cradle runs" -- \
        propnet eval --model target/authors/cradle.pnb --data "$D/cradle_train_extra.safetensors" --from 500 --json
    rec accuracy-rope-authors-valid600 --note "original simulator; the rope-long run's validation split (rope_train 600-699)" -- \
        propnet eval --model target/authors/rope.pnb --data "$D/rope_train.safetensors" --from 600 --limit 100 --json
    rec accuracy-cradle-authors-valid100 --note "original simulator; the cradle-long run's validation split (cradle_train 100-199)" -- \
        propnet eval --model target/authors/cradle.pnb --data "$D/cradle_train.safetensors" --from 100 --limit 100 --json
    for m in in mcu; do
        rec accuracy-rope-$m-train760 --note "original simulator; held out from training, used to select" -- \
            propnet eval --model models/rope-$m.pnb --data "$D/rope_train.safetensors" --from 760 --json
    done
    rec accuracy-rope-propnet-train760 --note "original simulator; never trained or selected on" -- \
        propnet eval --model models/rope-propnet.pnb --data "$D/rope_train.safetensors" --from 760 --json
    rec accuracy-rope-propnet-train700 --note "original simulator; the rope test split: never trained or selected on" -- \
        propnet eval --model models/rope-propnet.pnb --data "$D/rope_train.safetensors" --from 700 --json
    local test="our rope generator (seed 7601) from the first states of rope_train 760-799, 400 rollouts: the rope models' held-out test set"
    local val="our rope generator (seed 7602) from the first states of rope_train 600-699, 400 rollouts: the rope runs' selection set"
    for m in models/rope-propnet.pnb models/rope-in.pnb target/authors/rope.pnb; do
        local l; l=$(basename "$m" .pnb); l=${l#rope-}; [ "$l" = rope ] && l=authors
        rec accuracy-rope-$l-test7601 --note "$test" -- \
            propnet eval --model "$m" --data target/data/rope_test7601.safetensors --json
    done
    for m in models/rope-propnet.pnb target/authors/rope.pnb; do
        local l; l=$(basename "$m" .pnb); [ "$l" = rope ] && l=authors || l=propnet
        rec accuracy-rope-$l-val7602 --note "$val" -- \
            propnet eval --model "$m" --data target/data/rope_val7602.safetensors --json
    done
    rec accuracy-rope-authors-train760 --note "original simulator" -- \
        propnet eval --model target/authors/rope.pnb --data "$D/rope_train.safetensors" --from 760 --json
    rec accuracy-rope-authors-train700 --note "original simulator; the rope test split (rope_train 700-799): never trained or selected on by the rope runs to come (the shipped rope models saw 0-759)" -- \
        propnet eval --model target/authors/rope.pnb --data "$D/rope_train.safetensors" --from 700 --json
    for m in models/rope-propnet.pnb target/authors/rope.pnb; do
        local l; l=$(basename "$m" .pnb); [ "$l" = rope ] && l=authors || l=propnet
        rec accuracy-rope-$l-selstart200 --note "our generator from the first states of rope_train 760-799 (seed 7100): never trained or selected on" -- \
            propnet eval --model "$m" --data target/data/rope_selstart200.safetensors --json
    done
}

authors10() {
    for s in cradle rope; do
        for m in propnet in mcu; do
            rec authors10-$s-$m -- propnet check-reference --model models/$s-$m.pnb --scene $s --valid-dir "$A" --json
        done
    done
    rec authors10-cradle-mcu-l2 -- propnet check-reference --model models/cradle-mcu-l2.pnb --scene cradle --valid-dir "$A" --json
}

box() {
    for m in propnet in; do
        rec accuracy-box-$m-train760 --note "original simulator; held out from training, used to select" -- \
            propnet eval --model models/box-$m.pnb --data "$D/box_train.safetensors" --from 760 --json
    done
    rec accuracy-box-authors-train760 --note "original simulator" -- \
        propnet eval --model target/authors/box.pnb --data "$D/box_train.safetensors" --from 760 --json
    # The roller on the pushes its own latent MPC sends, beside random pushes.
    "$P" control --task box --protocol authors --episodes 40 --seed 32 --model PropNet=models/box-propnet.pnb \
        --box-data target/data/box_mpc32.safetensors
    "$P" generate --scene box --rollouts 40 --seed 8102 --out target/data/box_valid8102.safetensors
    rec accuracy-box-propnet-mpc32 --note "the shipped box PropNet on 40 episodes of its own latent MPC (authors' protocol, seed 32; propnet control --box-data), beside its random-push validation rollouts (box_valid8102)" -- \
        propnet eval --model models/box-propnet.pnb --data target/data/box_mpc32.safetensors --json
    rec accuracy-box-propnet-valid8102 --note "the shipped box PropNet on the 40 random-push validation rollouts of its roller stages" -- \
        propnet eval --model models/box-propnet.pnb --data target/data/box_valid8102.safetensors --json
    rec box-latent-chamfer --note "per episode: 12 constant pushes over U(-600, 100), ranked by latent distance and by Chamfer distance to the goal" -- \
        propnet box-latent --model PropNet=models/box-propnet.pnb --model IN=models/box-in.pnb \
        --model authors=target/authors/box.pnb --episodes 20 --speeds 12 --json
    rec box-latent-chamfer-authors --note "the authors' protocol's episodes; per episode: 12 pushes at velocities redrawn every step about means over U(-600, 100), ranked by latent distance and by Chamfer distance to the goal" -- \
        propnet box-latent --protocol authors --model PropNet=models/box-propnet.pnb --model IN=models/box-in.pnb \
        --model authors=target/authors/box.pnb --episodes 20 --speeds 12 --json
}

sizes() {
    for m in cradle-propnet cradle-in cradle-mcu cradle-mcu-l2; do
        rec size-$m -- propnet info --model models/$m.pnb --objects 10 --relations 18 --json
    done
    for m in rope-propnet rope-in; do
        rec size-$m -- propnet info --model models/$m.pnb --objects 17 --relations 309 --json
        rec size-$m-longest -- propnet info --model models/$m.pnb --objects 22 --relations 514 --json
    done
    rec size-rope-mcu -- propnet info --model models/rope-mcu.pnb --objects 17 --relations 84 --json
    for m in box-propnet box-in; do
        rec size-$m -- propnet info --model models/$m.pnb --objects 20 --relations 400 --json
    done
}

speed() {
    # One thread on both sides (ours, and burn-flex on the same weights and graph); the
    # default build, then the same with every crate built for this CPU. A CPU with AVX-512
    # runs other kernels than one with AVX2 only: its records are named `-avx512`.
    local blobs=(models/cradle-propnet.pnb models/cradle-mcu.pnb models/rope-propnet.pnb
        target/authors/cradle.pnb target/authors/rope.pnb)
    local isa=""
    grep -qw avx512f /proc/cpuinfo && isa="-avx512"
    RAYON_NUM_THREADS=1 rec speed-forward-step$isa "${LOAD[@]}" -- \
        cargo run --release -q -p propnet-tests --example steptime -- "${blobs[@]}"
    RAYON_NUM_THREADS=1 rec speed-forward-step$isa-native "${LOAD[@]}" -- \
        env CARGO_TARGET_DIR=target/native RUSTFLAGS="-C target-cpu=native" \
        cargo run --release -q -p propnet-tests --example steptime -- "${blobs[@]}"
}

scenes() {
    rec scene-cradle-train -- propnet validate-scene --scene cradle --data "$D/cradle_train.safetensors" --json
    rec scene-rope-train -- propnet validate-scene --scene rope --data "$D/rope_train.safetensors" --limit 200 --json
    rec scene-box-train -- propnet validate-scene --scene box --data "$D/box_train.safetensors" --limit 200
}

curves() {
    rec curve-cradle-long --note "the run that made models/cradle-propnet.pnb; validation = cradle_train 100-199, held out from training; the authors at the 440 M samples of their schedule" -- propnet curve --run runs/history/cradle-long \
        --reference "authors=440e6=results/accuracy-cradle-authors-valid100.json" --every 10 \
        --png docs/figures/curve-cradle-propnet.png --speed-png docs/figures/speed-cradle-propnet.png --json
    rec curve-cradle-mcu --note "the run that made models/cradle-mcu.pnb (runs/history/cradle-mcu); validation = cradle_train 100-199, held out from training (a diverged rollout counts as MSE 1e30); the authors' published-size checkpoint at the 440 M samples of their schedule" -- \
        propnet curve --run runs/history/cradle-mcu --reference "authors=440e6=results/accuracy-cradle-authors-valid100.json" --every 20 \
        --png docs/figures/curve-cradle-mcu.png --speed-png docs/figures/speed-cradle-mcu.png --json
    rec curve-cradle-mcu-l2 --note "the run that made models/cradle-mcu-l2.pnb (runs/history/cradle-mcu-l2); validation = cradle_train 100-199, held out from training (a diverged rollout counts as MSE 1e30); the authors' published-size checkpoint at the 440 M samples of their schedule" -- \
        propnet curve --run runs/history/cradle-mcu-l2 --reference "authors=440e6=results/accuracy-cradle-authors-valid100.json" --every 20 \
        --png docs/figures/curve-cradle-mcu-l2.png --speed-png docs/figures/speed-cradle-mcu-l2.png --json
    rec curve-rope-long --note "the one-step rope run (runs/history/rope-long), whose epoch-188 average starts runs/rope-u5; validation = rope_train 600-699, held out from training; the authors at the 150 M samples of their schedule" -- \
        propnet curve --run runs/history/rope-long --reference "authors=150e6=results/accuracy-rope-authors-valid600.json" \
        --every 10 --png docs/figures/curve-rope-propnet.png --speed-png docs/figures/speed-rope-propnet.png --json
    # The model-free baseline's runs (propnet ppo; docs/CONTROL.md).
    for r in rope rope-authors box box-authors; do
        rec ppo-curve-$r -- propnet curve --run runs/history/$r-ppo --every 50 --png docs/figures/ppo-curve-$r.png --json
    done
}

firmware() {
    rec firmware-counts -- cargo run --release -q -p propnet-tests --example firmware_counts
    rec firmware-cycles --note "Cortex-M4 TRM cycles per executed instruction (propnet-firmware-sim/src/cycles.rs: P = 2, SDIV 7, loads/stores pipelined), no flash wait states (ART hits, data in SRAM or the ART data cache), 168 MHz" -- \
        cargo run --release -q -p propnet-tests --example firmware_cycles
    rec firmware-cycles-vmla --note "as firmware-cycles, with LLVM's slow-VMLA flag off for the Cortex-M4 (-C target-feature=-slowfpvmlx): multiply-adds as VMLA (3 cycles) instead of VMUL + VADD (1 + 1); the published-size cradle bench's states after 3 steps came out the same bits" -- \
        env CARGO_TARGET_THUMBV7EM_NONE_EABIHF_RUSTFLAGS="-C target-feature=-slowfpvmlx" \
        cargo run --release -q -p propnet-tests --example firmware_cycles
    rec firmware-loop-rope --note "the rope-mcu controller inside the QEMU firmware beside the host's copy, typical faults; instructions under QEMU -icount" -- \
        propnet-firmware-sim --task rope --mcu --qemu --episodes 1 --json
    rec firmware-bench-cradle-mcu --note "the fault bench (host, the M4 clock), typical faults, 5 episodes: the L = 3 microcontroller model in the cradle's planning loop" -- \
        propnet-firmware-sim --task cradle --mcu --episodes 5 --json
    rec firmware-bench-cradle-mcu-l2 --note "the fault bench (host, the M4 clock), typical faults, 5 episodes: the real-time L = 2 microcontroller model in the cradle's planning loop" -- \
        propnet-firmware-sim --task cradle --mcu --model models/cradle-mcu-l2.pnb --episodes 5 --json
    rec firmware-loop-cradle --note "the cradle-mcu angle planner inside the QEMU firmware beside the host's copy, typical faults, 50 planning ticks; instructions under QEMU -icount" -- \
        propnet-firmware-sim --task cradle --mcu --qemu --episodes 1 --json
}

mainjob() {
    rec mainjob-rope "${LOAD[@]}" -- propnet-firmware-sim --task rope --mcu --episodes 1 --json
    rec mainjob-rope-5 "${LOAD[@]}" -- propnet-firmware-sim --task rope --mcu --episodes 5 --json
    rec mainjob-rope-published "${LOAD[@]}" --note "the published-size rope PropNet in the main job's controller" -- \
        propnet-firmware-sim --task rope --episodes 1 --json
}

control() {
    rec control-cradle "${LOAD[@]}" -- propnet control --task cradle --model PropNet=models/cradle-propnet.pnb \
        --model IN=models/cradle-in.pnb --model authors=target/authors/cradle.pnb --json
    rec control-cradle-mcu "${LOAD[@]}" --note "the paper's cradle protocol with the microcontroller model on the host (same planner and targets as control-cradle)" -- \
        propnet control --task cradle --model MCU=models/cradle-mcu.pnb --json
    rec control-cradle-mcu-l2 "${LOAD[@]}" --note "the paper's cradle protocol with the real-time microcontroller model on the host (same planner and targets as control-cradle)" -- \
        propnet control --task cradle --model MCU-L2=models/cradle-mcu-l2.pnb --json
    rec control-rope "${LOAD[@]}" -- propnet control --task rope --episodes 20 --cache runs/control-rope/episodes.jsonl --json
    rec control-rope-mcu --note "the microcontroller configuration on the host (MpcSettings::mcu: chain graph, horizon 3, one Adam iteration of lr 40 per tick, its plan unevaluated), the episodes of control-rope" -- \
        propnet control --task rope --model MCU=models/rope-mcu.pnb --rope-graph chain --horizon 3 --iters 1 --lr-rope 40 \
        --last-unevaluated --episodes 20 --gif target/control-rope-mcu.gif --json
    rec control-rope-adapt2020 "${LOAD[@]}" --note "validation episodes (seed 2020) of our rope protocol, Bias and Adapt: how far online adaptation brings the radius attributes back" -- \
        propnet control --task rope --seed 2020 --episodes 10 --conditions bias --conditions adapt \
        --model PropNet=models/rope-propnet.pnb --model authors=target/authors/rope.pnb --gif target/control-rope-adapt.gif --json
    rec control-rope-adapt2020-lr50 "${LOAD[@]}" --note "as control-rope-adapt2020, the adaptation's learning rate 100 times larger" -- \
        propnet control --task rope --seed 2020 --episodes 10 --conditions bias --conditions adapt --adapt-lr 50 \
        --model PropNet=models/rope-propnet.pnb --model authors=target/authors/rope.pnb --gif target/control-rope-adapt.gif --json
    rec control-rope-adapt2020-shared "${LOAD[@]}" --note "validation episodes (seed 2020) of our rope protocol, Adapt with one radius factor shared by all objects (lr 5, the first 20 steps; chosen among lr 1, 2, 5, 50 and 20 or 40 steps on 5 of these episodes by the radius error): how far it brings the radius attributes back" -- \
        propnet control --task rope --seed 2020 --episodes 10 --conditions adapt --adapt-shared --adapt-lr 5 \
        --model PropNet=models/rope-propnet.pnb --model IN=models/rope-in.pnb --model authors=target/authors/rope.pnb \
        --gif target/control-rope-adapt.gif --json
    rec control-rope-drl --note "the model-free baseline (propnet ppo, runs/history/rope-ppo) beside PD, 20 episodes per condition" -- \
        propnet control --task rope --model DRL=runs/history/rope-ppo/best.json --episodes 20 --gif target/control-rope-drl.gif --json
    # 100 ticks of 8-13 s per episode and published-size model (three sharing 2 cores): the
    # episodes are kept in runs/control-rope-authors/ as they end (--cache), so it resumes.
    rec control-rope-authors --note "the authors' released MPC's rope protocol (100-step episodes, goals from 100 steps of their random forces, the plan to the episode's end, Adam lr 3, 100 iterations at the first tick and 10 later), Adapt with one radius factor shared by all objects (lr 5, chosen on control-rope-adapt2020-shared's validation episodes), 10 episodes per condition; episodes kept in runs/control-rope-authors/episodes.jsonl as they ended" -- \
        propnet control --task rope --protocol authors --episodes 10 --adapt-shared --adapt-lr 5 --model PropNet=models/rope-propnet.pnb \
        --model IN=models/rope-in.pnb --model authors=target/authors/rope.pnb --model DRL=runs/history/rope-authors-ppo/best.json \
        --cache runs/control-rope-authors/episodes.jsonl --gif target/control-rope-authors.gif --json
    rec control-rope-authors-baselines --note "the authors' rope protocol, PD and the model-free policy only, 10 episodes per condition (the MPC rows: control-rope-authors)" -- \
        propnet control --task rope --protocol authors --episodes 10 --model DRL=runs/history/rope-authors-ppo/best.json \
        --gif target/control-rope-authors-baselines.gif --json
    rec control-box "${LOAD[@]}" -- propnet control --task box --episodes 100 --model PropNet=models/box-propnet.pnb \
        --model IN=models/box-in.pnb --model authors=target/authors/box.pnb --model DRL=runs/history/box-ppo/best.json --json
    rec control-box-authors --note "the authors' released MPC's box protocol: 100 pushes after a still step, the goal pile from 100 pusher velocities U(-600, 100) redrawn every step, the plan starting at -600; the latent MPC's default, each tick the cheapest of the warm-started plan and 12 constant velocities, no Adam step" -- \
        propnet control --task box --protocol authors --episodes 1000 --model PropNet=models/box-propnet.pnb \
        --model IN=models/box-in.pnb --model authors=target/authors/box.pnb --model DRL=runs/history/box-authors-ppo/best.json --json
    # The same episodes with the gradient planner (20 Adam steps a tick, no scan), the better
    # one for the authors' checkpoint.
    rec control-box-adam --note "our box protocol, the latent MPC with 20 Adam steps a tick (lr 30) and no scan" -- \
        propnet control --task box --episodes 100 --scan 0 --iters 20 --model PropNet=models/box-propnet.pnb \
        --model IN=models/box-in.pnb --model authors=target/authors/box.pnb --json
    rec control-box-authors-adam --note "the authors' box protocol, the latent MPC with 20 Adam steps a tick (lr 30) and no scan" -- \
        propnet control --task box --protocol authors --episodes 100 --scan 0 --iters 20 --model PropNet=models/box-propnet.pnb \
        --model IN=models/box-in.pnb --model authors=target/authors/box.pnb --json
    # The validation episodes the box models were chosen on.
    for v in 4242:30 2021:20; do
        rec control-box-authors-val${v%:*} --note "validation episodes (seed ${v%:*}) of the authors' box protocol, on which the shipped box models and the MPC's default were chosen" -- \
            propnet control --task box --protocol authors --episodes ${v#*:} --seed ${v%:*} --model PropNet=models/box-propnet.pnb \
            --model IN=models/box-in.pnb --model authors=target/authors/box.pnb --model DRL=runs/history/box-authors-ppo/best.json \
            --gif target/control-box-val.gif --json
    done
}

groups=("$@")
[ ${#groups[@]} -eq 0 ] && groups=(data parity accuracy curves authors10 box sizes speed scenes firmware mainjob control)
for g in "${groups[@]}"; do
    echo "== $g"
    "$g"
done
"$P" report
