"""Reading ahead: the next frame decodes on a second thread while this one is measured."""

from __future__ import annotations

import queue
import threading
from collections.abc import Iterable, Iterator
from typing import Any

__all__ = ["prefetched"]


def prefetched(items: Iterable[Any]) -> Iterator[Any]:
    """``items``, produced one ahead on a second thread (image decoding releases the GIL, so the
    next frame decodes while this one is measured). Errors surface in the consumer, in order.

    One ahead exactly: the producer starts on item n+1 only once the consumer has taken item n,
    so at most two items exist at a time (a queue of one would hold a third: the one waiting in
    the queue while the producer makes the next).
    """
    box: queue.Queue = queue.Queue(maxsize=1)
    taken = threading.Semaphore(1)  # the producer's permit to make one more item
    done = object()
    stop = threading.Event()

    def produce() -> None:
        try:
            it = iter(items)
            while True:
                while not taken.acquire(timeout=0.1):
                    if stop.is_set():
                        return
                if stop.is_set():
                    return
                item = next(it, done)
                box.put((item, None))
                if item is done:
                    return
                del item  # the consumer holds it now; the producer keeps no reference
        except BaseException as exc:  # handed to the consumer, raised there
            box.put((done, exc))

    worker = threading.Thread(target=produce, name="modar-prefetch", daemon=True)
    worker.start()
    try:
        while True:
            item, exc = box.get()
            if item is done:
                if exc is not None:
                    raise exc
                return
            taken.release()  # item n is ours: the producer may start on item n+1
            yield item
            del item
    finally:
        stop.set()
        taken.release()
        worker.join(timeout=5.0)
