"""The property-conditioned grasping policy (the paper's M_phys) and its baselines.

An ACT-style CVAE transformer (`network.Policy`) over the wrist RGB frame, the hand's proprio and,
for method "phys", a property token (`property_token`); "act" drops the token and "vitacformer"
adds a tactile token with visual-tactile cross-attention. `config` holds the validated
configurations and presets, `objective` the normaliser, batch sampling, loss and train step.
"""
