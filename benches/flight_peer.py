"""Benchmark client (not a test) for `raidstore serve`.

    python flight_peer.py STORE URI single REPEATS
        The GROUP BY query through ADBC Flight SQL against DuckDB reading the same
        Parquet files (exactly those of the tables' current Delta versions), both
        from this one Python process; prints JSON with the median seconds of each.
    python flight_peer.py STORE URI concurrent CLIENTS SECONDS
        CLIENTS processes, each with its own ADBC connection, run the query in a
        loop for SECONDS; prints JSON with queries/s, latency p50/p99 and errors.
"""
import json
import multiprocessing as mp
import statistics
import sys
import time

QUERY = (
    "SELECT e.task_index AS task, avg(s.action[1]) AS a "
    "FROM steps s JOIN episodes e ON s.episode_id = e.episode_id "
    "GROUP BY e.task_index ORDER BY task"
)


def adbc_connection(uri):
    import adbc_driver_flightsql.dbapi as flight_sql

    return flight_sql.connect(uri)


def adbc_query(conn):
    with conn.cursor() as cur:
        cur.execute(QUERY)
        return cur.fetch_arrow_table().to_pylist()


def duckdb_query(con, store):
    from deltalake import DeltaTable

    files = {t: DeltaTable(f"{store}/tables/{t}").file_uris() for t in ("steps", "episodes")}
    sql = QUERY.replace("FROM steps s", f"FROM read_parquet({files['steps']!r}) s").replace(
        "JOIN episodes e", f"JOIN read_parquet({files['episodes']!r}) e"
    )
    return [dict(zip(("task", "a"), r)) for r in con.execute(sql).fetchall()]


def timed(f, repeats):
    f()  # warm-up: page cache, connections, plan caches
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        rows = f()
        times.append(time.perf_counter() - t)
    return statistics.median(times), rows


def single(store, uri, repeats):
    import duckdb

    conn = adbc_connection(uri)
    con = duckdb.connect()
    ours, ours_rows = timed(lambda: adbc_query(conn), repeats)
    peer, peer_rows = timed(lambda: duckdb_query(con, store), repeats)
    same = len(ours_rows) == len(peer_rows) and all(
        a["task"] == b["task"] and abs(a["a"] - b["a"]) < 1e-6 for a, b in zip(ours_rows, peer_rows)
    )
    print(json.dumps({"adbc_s": ours, "duckdb_s": peer, "groups": len(ours_rows), "same_rows": same}))


def client(uri, seconds, out):
    conn = adbc_connection(uri)
    lat, errors = [], 0
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        t = time.perf_counter()
        try:
            adbc_query(conn)
            lat.append(time.perf_counter() - t)
        except Exception:  # counted, reported
            errors += 1
    out.put((lat, errors))


def concurrent(uri, clients, seconds):
    q = mp.Queue()
    procs = [mp.Process(target=client, args=(uri, seconds, q)) for _ in range(clients)]
    for p in procs:
        p.start()
    results = [q.get() for _ in procs]
    for p in procs:
        p.join()
    lat = sorted(x for r in results for x in r[0])
    errors = sum(r[1] for r in results)
    p99 = lat[min(len(lat) - 1, int(0.99 * len(lat)))] if lat else None
    print(json.dumps({
        "clients": clients, "seconds": seconds, "queries": len(lat), "errors": errors,
        "qps": len(lat) / seconds, "p50_s": statistics.median(lat) if lat else None, "p99_s": p99,
    }))


if __name__ == "__main__":
    store, uri, mode = sys.argv[1:4]
    if mode == "single":
        single(store, uri, int(sys.argv[4]))
    else:
        concurrent(uri, int(sys.argv[4]), float(sys.argv[5]))
