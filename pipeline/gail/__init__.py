"""GAIL for aircraft trajectories (paper §3, §4.3, Algorithm 1, §5.1): vectorised torch environment,
networks, behavioural cloning, GAE, TRPO, the GAIL trainer, policy IO and batched rollouts.

Entry points: ``pipeline.gail.config.GailConfig``, ``pipeline.gail.bc.behaviour_clone``,
``pipeline.gail.trainer.train_gail``, ``pipeline.gail.policy_io.{save_policy, load_policy}``,
``pipeline.gail.rollout.{StartBatch, rollout}``, ``pipeline.gail.weather_torch.TorchWeather``.
"""
