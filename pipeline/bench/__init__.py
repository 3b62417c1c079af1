"""Benchmarks: the build and the loader measured against their baselines in one run (`pipeline bench`).

- `pipeline.bench.harness`: `BenchOptions`, `run_bench(opts) -> dict` (the whole run).
- `pipeline.bench.build_bench`: pipeline builds on a warm cluster, shard/source bytes, cProfile of a stage.
- `pipeline.bench.baseline`: the single-process nuscenes-devkit script (`python -m pipeline.bench.baseline`).
- `pipeline.bench.loader_bench`: recipe throughput vs the JPEG decode bound, DataLoader scaling, memory.
- `pipeline.bench.index_scale`: the index stage on trainval-scale metadata.
- `pipeline.bench.measure`, `machine`, `report`: counters and RSS sampling, machine description, Markdown.
"""
