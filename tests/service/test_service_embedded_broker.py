"""The embedded broker with several producers and consumers at once, as on one machine: the API and
the reaper send while worker processes poll. Every message arrives whole, exactly once, and a file
that is not a message is set aside without stopping a consumer."""

from __future__ import annotations

import multiprocessing as mp
from pathlib import Path
from queue import Empty

from dockanywhere.service.embedded_broker import REJECTED, SCHEME
from kombu import Connection

N_PER_PRODUCER = 150
PAYLOAD = "x" * 20000  # large enough that a write is not one atomic page


def _connection(root: str) -> Connection:
    folder = str(Path(root) / "queue")
    return Connection(
        f"{SCHEME}://",
        transport_options={"data_folder_in": folder, "data_folder_out": folder, "control_folder": root},
    )


def _produce(root: str, who: int) -> None:
    with _connection(root) as conn:
        q = conn.SimpleQueue("jobs")
        for i in range(N_PER_PRODUCER):
            q.put({"id": f"{who}-{i}", "pad": PAYLOAD})
        q.close()


def _consume(root: str, out: mp.Queue, ready, idle_s: float) -> None:
    got = []
    with _connection(root) as conn:
        q = conn.SimpleQueue("jobs")
        ready.release()
        while True:
            try:
                message = q.get(timeout=idle_s)
            except Empty:
                break
            assert message.payload["pad"] == PAYLOAD
            got.append(message.payload["id"])
            message.ack()
        q.close()
    out.put(got)


def test_concurrent_producers_and_consumers_get_every_message_once(tmp_path):
    (tmp_path / "queue").mkdir()
    ctx = mp.get_context("spawn")
    out, ready = ctx.Queue(), ctx.Semaphore(0)
    consumers = [ctx.Process(target=_consume, args=(str(tmp_path), out, ready, 5.0)) for _ in range(2)]
    producers = [ctx.Process(target=_produce, args=(str(tmp_path), who)) for who in range(2)]
    for p in consumers:
        p.start()
    for _ in consumers:  # both poll before the first message is sent
        assert ready.acquire(timeout=60)
    for p in producers:
        p.start()
    received = [out.get(timeout=120) for _ in consumers]
    for p in consumers + producers:
        p.join(timeout=30)
        assert p.exitcode == 0
    ids = [i for got in received for i in got]
    assert sorted(ids) == sorted(f"{w}-{i}" for w in range(2) for i in range(N_PER_PRODUCER))
    assert all(received), "one consumer got nothing: the test did not exercise concurrent claims"


def test_a_torn_message_is_set_aside_and_the_next_one_delivered(tmp_path):
    queue = tmp_path / "queue"
    queue.mkdir()
    (queue / "000000000000001_torn.jobs.msg").write_bytes(b'{"body": "eyJ')  # a writer that died mid-write
    with _connection(str(tmp_path)) as conn:
        q = conn.SimpleQueue("jobs")
        q.put({"id": "after"})
        message = q.get(timeout=5)
        assert message.payload == {"id": "after"}
        message.ack()
        q.close()
    assert [p.name for p in (queue / REJECTED).iterdir()][0].endswith("_torn.jobs.msg")
