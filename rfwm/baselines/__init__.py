"""Baseline controllers the proposed one is compared with: the camera PID lane follower
(:mod:`rfwm.baselines.pid`, also the teacher of the behaviour-cloned policies), random
exploration (:mod:`rfwm.baselines.exploration`), the DQN (:mod:`rfwm.baselines.dqn`) and the
ViT-token predictor (:mod:`rfwm.baselines.vit`). Import the submodules: the DQN and ViT load torch."""
