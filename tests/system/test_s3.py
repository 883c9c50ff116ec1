"""Results in a real S3-compatible server (moto's, on loopback, with credentials). A grid trained,
lost with its head and resumed in a bucket, then fetched and reported, is
`tests/system/test_cluster.py`'s lost-head test."""

import pytest


def test_a_table_whose_writer_fails_midway_leaves_the_old_object(s3, monkeypatch):
    import pyarrow as pa
    import pyarrow.parquet as pq

    from uavbs.system import results

    fs, bucket = s3.fs, s3.bucket
    path = f"{bucket}/atomic/table.parquet"
    results.write_atomic(fs, path, pa.table({"a": [1, 2]}))
    write_table = pq.write_table

    def half_then_fail(table, where, filesystem=None, **kw):  # a writer that dies halfway
        sink = pa.BufferOutputStream()
        write_table(table, sink, **kw)
        half = sink.getvalue().to_pybytes()[:100]
        if filesystem is None:
            where.write(half)
        else:
            with filesystem.open_output_stream(where) as f:
                f.write(half)
        raise RuntimeError("the writer died")

    monkeypatch.setattr(results.pq, "write_table", half_then_fail)
    with pytest.raises(RuntimeError, match="the writer died"):
        results.write_atomic(fs, path, pa.table({"a": [3, 4, 5]}))
    monkeypatch.undo()
    assert pq.read_table(path, filesystem=fs).column("a").to_pylist() == [1, 2]  # the old one
