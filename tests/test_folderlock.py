"""io.folderlock: one holder at a time, no lock file left when the runs end; the export lock the same."""

from __future__ import annotations

import threading
import time

from vdbflow.export.lock import LOCK_FILE, STATE_LOCK, CacheLock
from vdbflow.io.folderlock import folder_lock


def test_the_lock_file_exists_only_while_it_is_held(tmp_path):
    (tmp_path / ".x.lock").write_text("")  # left by a crash: free, taken, and removed
    with folder_lock(tmp_path, ".x.lock") as p:
        assert p.exists()
    assert list(tmp_path.iterdir()) == []


def test_one_holder_at_a_time_while_the_file_comes_and_goes(tmp_path):
    """Waiters that opened a file its holder then removed lock the name again: never two holders,
    no lost update of a shared record."""
    inside, most, errors = [0], [0], []
    guard = threading.Lock()
    record = tmp_path / "count"
    record.write_text("0")

    def work():
        try:
            for _ in range(40):
                with folder_lock(tmp_path, ".x.lock", timeout=60):
                    with guard:
                        inside[0] += 1
                        most[0] = max(most[0], inside[0])
                    n = int(record.read_text())
                    time.sleep(0.0005)
                    record.write_text(str(n + 1))
                    with guard:
                        inside[0] -= 1
        except Exception as exc:  # pragma: no cover - reported below
            errors.append(exc)

    threads = [threading.Thread(target=work) for _ in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(120)
    assert not errors and most[0] == 1
    assert int(record.read_text()) == 6 * 40
    assert sorted(p.name for p in tmp_path.iterdir()) == ["count"]


def test_the_last_chunk_of_an_export_removes_the_export_lock(tmp_path):
    first = CacheLock(tmp_path, "digest")
    chunk = CacheLock(tmp_path, "digest")  # a chunk of the same export shares it
    assert first.alone and not chunk.alone
    first.release()
    assert (tmp_path / LOCK_FILE).exists()  # the chunk still holds it
    chunk.release()
    chunk.release()  # idempotent
    assert not (tmp_path / LOCK_FILE).exists() and not (tmp_path / STATE_LOCK).exists()
    again = CacheLock(tmp_path, "other")  # free for other settings now
    assert again.alone
    again.release()
    assert list(tmp_path.iterdir()) == []
