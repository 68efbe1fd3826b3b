"""The benchmarks and the card: the `bench_*` measurements, the Python-loop reference
planner they time against (`reference_plan`), and the card that runs them within a time
budget (`bench_all`, `card_parts`, `card_device`, `card_files`, `watched_process`,
`pytest_counts`, and `gpu_setup.sh` for a bare GPU machine). It may use the loop room."""
