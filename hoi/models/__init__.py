"""Networks more than one stage runs: the pseudo_label classifier (`grasp_classifier`), which the grasp
model's semantic accuracy reuses, and the per-point affordance network (`point_affordance`), whose maps
condition the grasp generator and `graspline grasp`."""
