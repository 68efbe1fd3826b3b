"""The closed loop: episodes observed, planned and executed step by step (`closed_loop`,
`step`, `executors`, `observations`, `rgbd_observer`), their settings (`loop_config`,
`cli`), records and metrics (`records`, `metrics`, `moves`), and the evaluations that run
it (`evaluate`, `planners`, `rollout`, `suite_runs`). This room imports nothing of the
bench or reports rooms."""
