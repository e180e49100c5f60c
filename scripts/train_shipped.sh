#!/usr/bin/env bash
# Rebuild every shipped checkpoint and the tuned filter from scratch on a CPU machine (the commands
# that made assets/; see assets/checkpoints/MODEL_CARD.md for times and metrics).
# 1. the shape-completion stages of ViHOPE (autoencoder, cGAN) in their own run, leaving the stage
#    snapshots stage_ae.pt / stage_gan.pt; 2. ViHOPE's pose stage (on cached frozen head inputs,
#    120 x 6,144 samples) + end-to-end stage + refit stage (fresh pose heads on the end-to-end
#    features, 120 x 6,144 cached samples), cosine learning rates, warm-started from
#    stage_gan.pt (release 5), then release 7's image stage + cGAN + pose + end-to-end + refit
#    stages on top of it (release 7), then release 9's long end-to-end + refit stages, then release
#    12's long cGAN stage + pose + end-to-end + refit stages, then release 13-15's (below; the shipped ViHOPE
#    votes over five refit heads that read the colour grid), and every
#    ablation from the snapshot it shares with the full model (No-Vis-MLP: the cGAN; the others:
#    the autoencoder), so only the switched part differs, then given the same training after
#    release 5 as ViHOPE (No-Vis-GAN: and release 12's long cGAN stage); 3. the baselines.
set -euo pipefail
cd "$(dirname "$0")/.."
. .venv/bin/activate
export MUJOCO_GL=${MUJOCO_GL:-egl}
DATA=data/vihope_default
R=runs
C=$R/vihope_completion
vihope-data generate --out "$DATA" --workers 2 --seed 0
common=(--data "$DATA" --preset default --pose-epochs 120 --e2e-epochs 10 --refit-epochs 120 --lr-schedule cosine --threads 1 --no-progress)
vihope-train --data "$DATA" --preset default --pose-epochs 0 --e2e-epochs 0 --threads 1 --no-progress --out $C
vihope-train "${common[@]}" --out $R/vihope_r5 --ae-epochs 0 --gan-epochs 0 \
             --init-from $C/stage_gan.pt --init-modules encoder,decoder,generator,discriminator,image_encoder
# release 7: the image stage (the image encoder learns rotation from the crop through an auxiliary
# head), then the cGAN, pose, end-to-end and refit stages again, warm-started from release 5's model
vihope-train --data "$DATA" --preset default --threads 2 --no-progress --out $R/vihope_r7 --image-pose-head \
             --ae-epochs 0 --image-epochs 40 --gan-epochs 6 --pose-epochs 120 --e2e-epochs 10 --refit-epochs 120 \
             --lr-schedule cosine --init-from $R/vihope_r5/model.pt \
             --init-modules encoder,decoder,generator,discriminator,image_encoder
# release 9: a long end-to-end stage (60 epochs at lr 2e-4, cosine; release 7 had 10 at 5e-5) from
# the whole release-7 model, then the refit stage again
vihope-train --data "$DATA" --preset default --threads 1 --no-progress --out $R/vihope_r9 --image-pose-head \
             --ae-epochs 0 --image-epochs 0 --gan-epochs 0 --pose-epochs 0 --e2e-epochs 60 --refit-epochs 120 \
             --lr-e2e 2e-4 --lr-schedule cosine --init-from $R/vihope_r7/model.pt
# release 12 (session 12): a long cGAN stage (40 epochs) on release 9, then the
# pose, end-to-end (30 at 2e-4) and refit stages again; the refit snapshot was the better one on validation
long_gan=(--preset default --threads 1 --no-progress --image-pose-head --ae-epochs 0 --image-epochs 0 --gan-epochs 40
          --pose-epochs 120 --e2e-epochs 30 --refit-epochs 120 --lr-e2e 2e-4 --lr-schedule cosine
          --init-modules encoder,decoder,generator,discriminator,image_encoder,image_pose_head)
vihope-train --data "$DATA" "${long_gan[@]}" --out $R/vihope_r12 --init-from $R/vihope_r9/model.pt
# release 13 (session 13): 60 more cGAN epochs at 2e-4 (only this run's pose snapshot is used), then the
# end-to-end stage with the Jaccard weight 300 (the paper's 30 lets the point-cloud loss undo the completion
# there), then the refit stage (seed 0 in the end-to-end run; seeds 1-4 below)
vihope-train --data "$DATA" --preset default --threads 1 --no-progress --out $R/vihope_r13_gan --image-pose-head \
             --ae-epochs 0 --image-epochs 0 --gan-epochs 60 --lr-gan 2e-4 --pose-epochs 120 --e2e-epochs 0 --refit-epochs 0 \
             --lr-schedule cosine --init-from $R/vihope_r12/stage_gan.pt \
             --init-modules encoder,decoder,generator,discriminator,image_encoder,image_pose_head
vihope-train --data "$DATA" --preset default --threads 1 --no-progress --out $R/vihope_r13_e2e --image-pose-head \
             --ae-epochs 0 --image-epochs 0 --gan-epochs 0 --pose-epochs 0 --e2e-epochs 30 --refit-epochs 120 \
             --lr-e2e 2e-4 --alpha-e2e 300 --lr-schedule cosine --init-from $R/vihope_r13_gan/stage_pose.pt
# refit_seeds RUN PREFIX "SEEDS" [vihope-train options]: the refit stage alone on RUN's end-to-end snapshot,
# one run PREFIX_sN per seed N, on $REFIT_DATA when set (else $DATA); the seeds share the frozen-input caches
# through $R/feature_cache (computed by the first seed, read by the others; results unchanged)
refit_seeds() {
  local run=$1 prefix=$2 seeds=$3 seed
  shift 3
  for seed in $seeds; do
    vihope-train --data "${REFIT_DATA:-$DATA}" --preset default --threads 1 --no-progress --out "${prefix}_s$seed" "$@" \
                 --feature-cache-dir $R/feature_cache \
                 --image-pose-head --ae-epochs 0 --image-epochs 0 --gan-epochs 0 --pose-epochs 0 --e2e-epochs 0 \
                 --refit-epochs 120 --lr-schedule cosine --init-from "$run/stage_e2e.pt" --seed $seed
  done
}
# ship_five_heads RUN PREFIX NAME [vihope-train options]: refit seeds 1-4 (runs PREFIX_s1..4), then
# assets/checkpoints/NAME.pt voting over RUN's own refit head and those four
ship_five_heads() {
  local run=$1 prefix=$2 name=$3
  shift 3
  refit_seeds "$run" "$prefix" "1 2 3 4" "$@"
  vihope-ensemble --out "assets/checkpoints/$name.pt" "$run/model.pt" "${prefix}"_s{1,2,3,4}/model.pt
}
# ship_five_color_heads RUN PREFIX NAME [vihope-train options]: five refit heads that also read the colour
# grid (--color-grid 4; RUN's own head does not, so seeds 0-4 are all refit), merged into NAME.pt
ship_five_color_heads() {
  local run=$1 prefix=$2 name=$3
  shift 3
  refit_seeds "$run" "$prefix" "0 1 2 3 4" --color-grid 4 "$@"
  vihope-ensemble --out "assets/checkpoints/$name.pt" "${prefix}"_s{0,1,2,3,4}/model.pt
}
# release 15 (the shipped ViHOPE, session 15): five refit heads on release 13's features that also read the
# colour grid, voting (release 14, session 14, was `ship_five_heads $R/vihope_r13_e2e $R/vihope_r13_refit
# vihope_default`: the same vote over five heads without the colour grid; release 13 was seed 2's refit alone)
# (release 15 was `ship_five_color_heads $R/vihope_r13_e2e $R/vihope_r15_color vihope_default`, on $DATA.)
# release 16 (session 17): the same five colour-grid heads on the same features, trained on twice the train
# trajectories: seeds 120-239 of every object generated beside the default's 0-119 and merged (the network
# itself has seen the default train split alone; validation and test are the default's)
vihope-data generate --out data/vihope_extra120 --workers 2 --seed 120 --splits train
[ -f data/vihope_x2/manifest.json ] || vihope-data merge --out data/vihope_x2 "$DATA" data/vihope_extra120
REFIT_DATA=data/vihope_x2 ship_five_color_heads $R/vihope_r13_e2e $R/vihope_r16_x2_color vihope_default
# release 17 (session 18): the end-to-end stage again, now on data/vihope_x2 (24 epochs at 2e-4, --alpha-e2e 300),
# from release 16's seed-0 member (release 13's network and one colour-grid head), then the run's own refit (seed 0)
# and three more refit seeds on its end-to-end snapshot, all on data/vihope_x2; four colour-grid heads voting
vihope-train --data data/vihope_x2 --preset default --threads 2 --no-progress --out $R/vihope_r17_e2e_x2 --image-pose-head \
             --color-grid 4 --ae-epochs 0 --image-epochs 0 --gan-epochs 0 --pose-epochs 0 --e2e-epochs 24 --refit-epochs 120 \
             --lr-e2e 2e-4 --alpha-e2e 300 --lr-schedule cosine --init-from $R/vihope_r16_x2_color_s0/model.pt --seed 0
REFIT_DATA=data/vihope_x2 refit_seeds $R/vihope_r17_e2e_x2 $R/vihope_r17_x2_color "1 2 3" --color-grid 4
vihope-ensemble --out assets/checkpoints/vihope_default.pt $R/vihope_r17_e2e_x2/model.pt $R/vihope_r17_x2_color_s{1,2,3}/model.pt
# release 18 (session 22; the heads were trained in session 21): four refit heads that read the colour grid and
# the depth cloud's surface orientation (--surface-grid 4), on release 17's network, on data/vihope_x2. Session 21
# warm-started them from release 17's file (assets/checkpoints/vihope_default.pt at this point), whose modules
# outside the heads are its end-to-end snapshot's: the same weights as $R/vihope_r17_e2e_x2/stage_e2e.pt here
REFIT_DATA=data/vihope_x2 refit_seeds $R/vihope_r17_e2e_x2 $R/vihope_r18_x2_surface "0 1 2 3" --color-grid 4 --surface-grid 4 \
             --init-modules encoder,decoder,generator,discriminator,image_encoder,image_pose_head
vihope-ensemble --out assets/checkpoints/vihope_default.pt $R/vihope_r18_x2_surface_s{0,1,2,3}/model.pt
# release 19 (session 26): the same four refits with heads that score a grid of 4,096 rotations (--rotation-bins
# 4096, vihope/models/rotation_bins.py) and MLPs of [512, 256], on the same network and data
grid_heads=(--color-grid 4 --surface-grid 4 --rotation-bins 4096 --head-hidden 512,256
            --init-modules encoder,decoder,generator,discriminator,image_encoder,image_pose_head)
REFIT_DATA=data/vihope_x2 refit_seeds $R/vihope_r17_e2e_x2 $R/vihope_r19_x2_bins "0 1 2 3" "${grid_heads[@]}"
vihope-ensemble --out assets/checkpoints/vihope_default.pt $R/vihope_r19_x2_bins_s{0,1,2,3}/model.pt
# release 20 (session 27): the same four grid-head refits on twice release 19's train trajectories: seeds 240-479
# of every object generated train-only beside data/vihope_x2's 0-239 and merged into data/vihope_x4 (the
# network itself is still release 17's; validation and test are the default's)
vihope-data generate --out data/vihope_extra240 --workers 2 --seed 240 --splits train
vihope-data generate --out data/vihope_extra360 --workers 2 --seed 360 --splits train
[ -f data/vihope_x4/manifest.json ] || vihope-data merge --out data/vihope_x4 "$DATA" data/vihope_extra120 \
                                                      data/vihope_extra240 data/vihope_extra360
REFIT_DATA=data/vihope_x4 refit_seeds $R/vihope_r17_e2e_x2 $R/vihope_r20_x4_bins "0 1 2 3" "${grid_heads[@]}"
vihope-ensemble --out assets/checkpoints/vihope_default.pt $R/vihope_r20_x4_bins_s{0,1,2,3}/model.pt
# release 21 (sessions 30-31): the same four grid-head refits on twice release 20's train trajectories: seeds
# 480-959 of every object generated train-only beside data/vihope_x4's 0-479 and merged into data/vihope_x8 (an
# epoch is 6,144 samples whatever the split's size, so these are release 20's optimiser steps exactly)
for extra in 480 600 720 840; do
  vihope-data generate --out data/vihope_extra$extra --workers 2 --seed $extra --splits train
done
[ -f data/vihope_x8/manifest.json ] || vihope-data merge --out data/vihope_x8 "$DATA" data/vihope_extra{120,240,360,480,600,720,840}
REFIT_DATA=data/vihope_x8 refit_seeds $R/vihope_r17_e2e_x2 $R/vihope_r21_x8_bins "0 1 2 3" "${grid_heads[@]}"
vihope-ensemble --out assets/checkpoints/vihope_default.pt $R/vihope_r21_x8_bins_s{0,1,2,3}/model.pt
# release 22 (session 34): release 21's file with a rotation-mode chooser (vihope/models/mode_chooser.py), fitted on
# eight train-only batches of seeds the heads never saw (960-1919 but 1200-1319, kept to check it); heads unchanged
for extra in 960 1080 1320 1440 1560 1680 1800 1920; do
  vihope-data generate --out data/vihope_extra$extra --workers 2 --seed $extra --splits train
done
cp assets/checkpoints/vihope_default.pt $R/vihope_r21.pt
vihope-chooser fit --checkpoint $R/vihope_r21.pt --out assets/checkpoints/vihope_default.pt --epochs 20 --seed 0 \
             --data data/vihope_extra960,data/vihope_extra1080,data/vihope_extra1320,data/vihope_extra1440,data/vihope_extra1560,data/vihope_extra1680,data/vihope_extra1800,data/vihope_extra1920
# release 24 (session 36): release 22's heads with a chooser that also reads the label side from two crop CNNs
# (vihope/models/label_side.py), four MLPs (seeds 0-3) on the same inputs, their scores averaged
cp assets/checkpoints/vihope_default.pt $R/vihope_r22.pt
extras=data/vihope_extra960,data/vihope_extra1080,data/vihope_extra1320,data/vihope_extra1440,data/vihope_extra1560,data/vihope_extra1680,data/vihope_extra1800,data/vihope_extra1920
vihope-chooser fit --checkpoint $R/vihope_r22.pt --out $R/vihope_r24_s0.pt --epochs 20 --seed 0 --label-side --data $extras
python scripts/chooser_seeds.py --checkpoint $R/vihope_r24_s0.pt --seeds 1,2,3 --data $extras --out-dir $R/vihope_r24_seeds \
             --eval data/vihope_default:val
vihope-chooser merge --out assets/checkpoints/vihope_default.pt $R/vihope_r24_s0.pt $R/vihope_r24_seeds/seed{1,2,3}.pt
# release 25 (session 37): release 24 with a pose refiner (vihope/models/pose_refiner.py) fitted on sixteen train-only
# batches the heads never saw (release 22's eight and session 35's eight, seeds 2040-2999); heads and chooser unchanged
for extra in 2040 2160 2280 2400 2520 2640 2760 2880; do
  vihope-data generate --out data/vihope_extra$extra --workers 2 --seed $extra --splits train
done
cp assets/checkpoints/vihope_default.pt $R/vihope_r24.pt
vihope-refiner fit --checkpoint $R/vihope_r24.pt --out assets/checkpoints/vihope_default.pt --epochs 10 --seed 0 \
             --max-deg 25 --augment-deg 5 --stored 256 \
             --data $extras,data/vihope_extra2040,data/vihope_extra2160,data/vihope_extra2280,data/vihope_extra2400,data/vihope_extra2520,data/vihope_extra2640,data/vihope_extra2760,data/vihope_extra2880
# release 26 (session 38): release 25 with its pose refiner refitted on the same sixteen clean batches plus four
# train-only batches through the sensor-noise suite's sensor (seeds 3120-3359, 3600-3839); everything else unchanged
# (fitted before session 39's depth outlier gate; run now, the noisy batches' clouds are gated, so the refiner
# written differs from the shipped one on those frames: session 40's rerun read validation 3.18 deg / 0.186 cm,
# the shipped 3.13 deg / 0.178 cm; assets/checkpoints/MODEL_CARD.md)
noisy=""
for extra in 3120 3240 3600 3720; do
  vihope-data generate --out data/vihope_noise$extra --workers 2 --seed $extra --splits train \
             --depth-noise 0.002 --depth-dropout 0.02 --mask-noise 0.3
  noisy="$noisy,data/vihope_noise$extra"
done
cp assets/checkpoints/vihope_default.pt $R/vihope_r25.pt
vihope-refiner fit --checkpoint $R/vihope_r25.pt --out assets/checkpoints/vihope_default.pt --epochs 10 --seed 0 \
             --max-deg 25 --augment-deg 5 --stored 256 \
             --data $extras,data/vihope_extra2040,data/vihope_extra2160,data/vihope_extra2280,data/vihope_extra2400,data/vihope_extra2520,data/vihope_extra2640,data/vihope_extra2760,data/vihope_extra2880$noisy
# ship_best_snapshot RUN NAME: copy RUN's snapshot after the end-to-end stage or after the refit, whichever
# has the lower Angular-S on the whole validation split, to assets/checkpoints/NAME.pt
ship_best_snapshot() {
  vihope-eval --data "$DATA" --split val --out "$1/val" --tactile-sweep '' --checkpoint "$1/model.pt" "$1/stage_e2e.pt"
  local best
  best=$(python -c 'import json, sys; m = json.load(open(sys.argv[1]))["methods"]
print(min(m, key=lambda e: e["angular_sym_deg"]["mean"])["checkpoint"])' "$1/val/results.json")
  cp "$best" "assets/checkpoints/$2.pt"
}
# the ablations' release-5 models, each from the snapshot it shares with the full model
for ablation in no_shape_completion no_tactile no_vis_gan no_point_cloud; do
  vihope-train "${common[@]}" --out $R/$ablation --ablation $ablation --ae-epochs 0 \
               --init-from $C/stage_ae.pt --init-modules encoder,decoder
done
vihope-train "${common[@]}" --out $R/no_vis_mlp --ablation no_vis_mlp --ae-epochs 0 --gan-epochs 0 \
             --init-from $C/stage_gan.pt --init-modules encoder,decoder,generator,discriminator,image_encoder
# the shipped ablations (sessions 10-11): what ViHOPE got after release 5 (image stage, cGAN stage
# where the model has one, pose stage, long end-to-end stage, refit), in one run on top of each
# ablation's release-5 model, so that every ablation is trained as the full model was
for ablation in no_shape_completion no_tactile no_vis_mlp no_vis_gan no_point_cloud; do
  gan=6 modules=encoder,decoder,generator,discriminator,image_encoder
  if [ "$ablation" = no_shape_completion ]; then gan=0 modules=encoder,decoder,image_encoder; fi
  vihope-train --data "$DATA" --preset default --threads 1 --no-progress --out $R/${ablation}_r11 \
               --ablation $ablation --image-pose-head --ae-epochs 0 --image-epochs 40 --gan-epochs $gan \
               --pose-epochs 120 --e2e-epochs 60 --refit-epochs 120 --lr-e2e 2e-4 --lr-schedule cosine \
               --init-from $R/$ablation/model.pt --init-modules $modules
  # (the refit is the better one for all but No-Vis-MLP)
  ship_best_snapshot $R/${ablation}_r11 $ablation
done
# session 12: No-Vis-GAN given release 12's long cGAN stage (the refit snapshot, the better one on validation)
vihope-train --data "$DATA" "${long_gan[@]}" --ablation no_vis_gan --out $R/no_vis_gan_r12 \
             --init-from assets/checkpoints/no_vis_gan.pt --export assets/checkpoints/no_vis_gan.pt
# sessions 13-14: No-Tactile, No-Vis-MLP and No-Point-Cloud given release 12's long cGAN stage, then release
# 13's end-to-end stage (--alpha-e2e 300) and the refit; ship whichever snapshot has the lower Angular-S on validation
for ablation in no_tactile no_vis_mlp no_point_cloud; do
  vihope-train --data "$DATA" --preset default --threads 1 --no-progress --out $R/${ablation}_r13_gan --ablation $ablation \
               --image-pose-head --ae-epochs 0 --image-epochs 0 --gan-epochs 40 --pose-epochs 0 --e2e-epochs 0 \
               --refit-epochs 0 --lr-schedule cosine --init-from assets/checkpoints/$ablation.pt \
               --init-modules encoder,decoder,generator,discriminator,image_encoder,image_pose_head
  vihope-train --data "$DATA" --preset default --threads 1 --no-progress --out $R/${ablation}_r13 --ablation $ablation \
               --image-pose-head --ae-epochs 0 --image-epochs 0 --gan-epochs 0 --pose-epochs 120 --e2e-epochs 30 \
               --refit-epochs 120 --lr-e2e 2e-4 --alpha-e2e 300 --lr-schedule cosine --init-from $R/${ablation}_r13_gan/stage_gan.pt
  ship_best_snapshot $R/${ablation}_r13 $ablation
done
# session 14: No-Vis-GAN given release 13's end-to-end stage (--alpha-e2e 300) and the refit on its session-12 pose snapshot
vihope-train --data "$DATA" --preset default --threads 1 --no-progress --out $R/no_vis_gan_r14 --ablation no_vis_gan \
             --image-pose-head --ae-epochs 0 --image-epochs 0 --gan-epochs 0 --pose-epochs 0 --e2e-epochs 30 \
             --refit-epochs 120 --lr-e2e 2e-4 --alpha-e2e 300 --lr-schedule cosine --init-from $R/no_vis_gan_r12/stage_pose.pt
# ... then five refit heads voting, as release 14 (better on validation than either snapshot: 43.4° against 46.7°)
ship_five_heads $R/no_vis_gan_r14 $R/no_vis_gan_r14_refit no_vis_gan --ablation no_vis_gan
# ... and No-Tactile's session-13 network the same five refit heads (validation 50.4° against 55.1° for its one head)
ship_five_heads $R/no_tactile_r13 $R/no_tactile_r14_refit no_tactile --ablation no_tactile
# session 15: the ablations whose heads can read the colour grid given five colour-grid refit heads on the
# network they already had, as release 15 (No-Vis-MLP has no image input to its heads, No-Point-Cloud no depth points)
ship_five_color_heads $R/no_shape_completion_r11 $R/no_shape_completion_r15_color no_shape_completion --ablation no_shape_completion
ship_five_color_heads $R/no_vis_gan_r14 $R/no_vis_gan_r15_color no_vis_gan --ablation no_vis_gan
ship_five_color_heads $R/no_tactile_r13 $R/no_tactile_r15_color no_tactile --ablation no_tactile
vihope-train --data "$DATA" --preset default --pose-epochs 78 --e2e-epochs 10 --lr-schedule cosine --threads 1 \
             --no-progress --out $R/vita --model vita --export assets/checkpoints/vita.pt
vihope-train --data "$DATA" --preset default --pose-epochs 78 --e2e-epochs 10 --lr-schedule cosine --threads 1 --no-progress \
             --out $R/densefusion --model densefusion --export assets/checkpoints/densefusion.pt
vihope-train --data "$DATA" --preset default --ae-epochs 6 --gan-epochs 4 --threads 1 --no-progress \
             --out $R/voxel_cnn --model voxel_cnn --export assets/checkpoints/voxel_cnn.pt
vihope-eval --data "$DATA" --split test --out $R/eval_test --threads 2 --checkpoint assets/checkpoints/*.pt
# the filters, each tuned on validation seeds: the shared one (methods without their own: ViTa-style,
# DenseFusion-style, ICP), ViHOPE's (session 9, retuned with the same grid for releases 13, 15, 16, 17, 18, 19, 20, 21 and 22; face consensus was tried in session 10 and not
# adopted, README "Face consensus"), and, with face consensus in the grid on the full suite's 220
# validation trajectories (session 10), the refiner's and the oracle's; the refiner's was retuned for
# release 20 in session 29 with confirm_agree_deg added to its grid (48 candidates, 12 min), and for release 21
# in session 32 with the same grid (40 min on a slower host; the grid's 48 candidates scored on every core), and
# checked for release 22 in session 34 (a tie with the file: kept)
vihope-bench tune-filter --suite quick --method "ViHOPE + ICP refine" --out assets/filter/pose_filter_tuned.json
vihope-bench tune-filter --suite standard --method ViHOPE --out assets/filter/pose_filter_vihope.json \
             --grid '{"rotation_measurement_noise": [0.08, 0.16, 0.32], "position_measurement_noise": [0.003, 0.006], "gate_deg": [35, 70, 120, 179.9], "confirm_frames": [3, 5, 8], "confirm_agree_deg": [25, 50]}'
face_grid='{"face_window": [0, 50, 100], "confirm_frames": [3, 5], "gate_deg": [35, 50], "rotation_measurement_noise": [0.08, 0.16], "position_measurement_noise": [0.003]}'
refine_grid='{"face_window": [0, 50, 100], "confirm_frames": [3, 5], "gate_deg": [35, 50], "confirm_agree_deg": [25, 50], "rotation_measurement_noise": [0.08, 0.16], "position_measurement_noise": [0.003]}'
vihope-bench tune-filter --suite full --method "ViHOPE + ICP refine" --out assets/filter/pose_filter_refine.json --grid "$refine_grid"
vihope-bench tune-filter --suite full --method "Oracle (1 cm, 3 deg, 15% flips)" --out assets/filter/pose_filter_oracle.json --grid "$face_grid"
