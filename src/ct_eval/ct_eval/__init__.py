"""Evaluation of Contact Tracing, kept out of the product: it depends on the stages, no stage on it.

| module | what |
|---|---|
| `synthetic` | synthetic manipulations with known truth at every frame (scenario library) |
| `metrics` | area-weighted IoU, boundary and centroid errors against the truth |
| `bench` | `ct-bench`: every stage's benchmark, one after the other |
| `bench_mesh` | `ct-bench-mesh`: objects, surface graphs, rendering |
| `bench_interpolate` | `ct-bench-interpolate`: interpolation accuracy and speed |
| `bench_interpolation_node` | `ct-bench-interpolation-node`: the Interpolate/GetContactFrame node's round trips |
| `bench_capture` | `ct-bench-capture`: the scan bag recorder and a simulated scan |
| `bench_turntable` | `python -m ct_eval.bench_turntable`: time per scan view on the emulated servo |
| `bench_images` | `python -m ct_eval.bench_images`: camera message building and serialising |
| `bench_sim_rig` | `python -m ct_eval.bench_sim_rig`: the simulated camera's render timings |
| `bench_reconstruct` | `ct-bench-reconstruct`: reconstruction on the simulated rig |
"""
