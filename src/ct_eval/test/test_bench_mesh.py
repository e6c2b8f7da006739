"""The benchmark command runs end to end on coarse meshes and prints its tables."""

from ct_eval import bench_mesh as bench


def test_bench_prints_tables(capsys, monkeypatch):
    monkeypatch.setattr(bench, "OBJECT_NAMES", ("box", "sphere"))
    bench.objects_table(0.008, 1)
    bench.graph_table(0.008, 2)
    out = capsys.readouterr().out
    assert "box" in out and "sphere" in out and "BFS path" in out and "Dijkstra" in out
