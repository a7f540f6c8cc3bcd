"""The papers' figures the page sets beside ours ("paper, on real data"), from shared REFERENCE.md: the
AffordGrasp supplementary material and the image hand-action paper. Units are ours; where the paper
gives none, the label says so."""
from __future__ import annotations

CLASSIFIER_ACCURACY = {"train": 0.9811, "val": 0.9790, "test": 0.9848}

POINT_AFFORDANCE = {"aiou": 0.855, "auc": 0.996, "sim": 0.948, "mae": 0.019}
POINT_AFFORDANCE_ACTION_AIOU = {"Pull": 0.717, "Support": 0.723}   # the two weakest actions it names

# OakInk, 4 heads
GRASPS = {"penetration_cm3_mean": 7.32, "displacement_cm_mean": 1.43, "contact_ratio": 0.98, "entropy": 2.94,
          "cluster_size": 3.74, "semantic_acc": 0.8008}
INFERENCE_S_PER_GRASP = 0.45

EXECUTION_SUCCESS = 0.9296       # CrossDex, the baseline it compares with: 0.9290
EXECUTION_MPJPE = 0.161          # unit not given in the paper
EXECUTION_FOL = 0.235            # neither unit nor meaning given in the paper

# image branch: ResNet152, two pathways, size head
ACTION_AFFORDANCE = {"rmse_mean": 14.80, "pearson_r_mean": 0.448, "accuracy_mean": 0.6435}
RANDOM_ACCURACY = 0.5
HUMAN_EVAL_ACCURACY = 0.42       # chance 0.25; palm 0.26
HUMAN_EVAL_CHANCE = 0.25
