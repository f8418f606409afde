"""The query service on its own: a child SWI-Prolog answering sandboxed goals from a
snapshot of the knowledge base, concurrently, and replaced when a query overruns."""

from __future__ import annotations

import asyncio

import pytest

from nrp.kb.query_service import QueryBusy, QueryService, QueryServiceDown


@pytest.fixture(scope="module")
def snapshot(kb, tmp_path_factory):
    path = tmp_path_factory.mktemp("queries") / "kb.snapshot"
    kb.save(path)
    return path


def run(coro):
    return asyncio.run(coro)


def test_answers_come_from_the_snapshot_and_back_to_their_askers(snapshot):
    async def scenario():
        service = QueryService(snapshot, threads=4, backlog=4)
        await service.start()
        try:
            goals = [f"X is {i} * 2" for i in range(8)]
            replies = await asyncio.gather(*(service.ask(g) for g in goals))
            assert [r["answers"] for r in replies] == [[{"X": 2 * i}] for i in range(8)]
            reply = await service.ask("subclass_of(shop:'HealingSalve', C)", max_answers=1)
            assert reply == {"answers": [{"C": "http://w3id.org/nrp/shop#HealingSalve"}], "truncated": True}
            reply = await service.ask("X is 10^5000")
            assert reply["error"]["type"] == "answer_too_large" and "4300 digits" in reply["error"]["message"]
        finally:
            await service.close()
    run(scenario())


def test_more_than_threads_plus_backlog_is_busy(snapshot):
    async def scenario():
        service = QueryService(snapshot, threads=1, backlog=1)
        await service.start()
        try:
            slow = [asyncio.create_task(service.ask("sleep(1)")) for _ in range(2)]
            await asyncio.sleep(0.2)
            with pytest.raises(QueryBusy):
                await service.ask("true")
            assert [r["answers"] for r in await asyncio.gather(*slow)] == [[{}], [{}]]
        finally:
            await service.close()
    run(scenario())


def test_a_query_stuck_past_its_limit_replaces_the_process(snapshot):
    """One GMP operation cannot be interrupted: 7^(5*10^7) takes about a second, far past a
    0.1 s limit plus 0.1 s of grace, so the service gives up on it and starts afresh."""
    async def scenario():
        service = QueryService(snapshot, threads=2, backlog=0, grace=0.1)
        await service.start()
        try:
            with pytest.raises(QueryServiceDown, match="not answered"):
                await service.ask("X is 7^(5*10^7)", time_limit=0.1)
            assert service.status()["overruns"] == 1 and not service.running
            assert (await service.ask("true"))["answers"] == [{}]
            assert service.status()["restarts"] == 1
        finally:
            await service.close()
    run(scenario())
