"""Drives `embodirsi supervise` with the official Python MCP client (ClientSession over
stdio_client) through a tiny RSI workflow (R0 and one round) to its last `r1/eval`,
killing the server with SIGKILL while R0's training job runs and reconnecting to a new
one.

Usage: mcp_client.py EMBODIRSI RUN_DIR SPEC_JSON. Prints one JSON line: the jobs, the
bad-input errors and both rounds' reports' trials.

Or: mcp_client.py --http URL TOKEN: plans to `eval` over streamable HTTP with the bearer
token, and checks that a client without it is refused. Prints the plan as one JSON line.
"""

import asyncio
import json
import os
import signal
import sys
import time

from mcp import ClientSession, StdioServerParameters
from mcp.client.stdio import stdio_client
from mcp.shared.exceptions import MCPError

if sys.argv[1] != "--http":
    EXE, RUN, SPEC = sys.argv[1], sys.argv[2], json.loads(sys.argv[3])


def reply(result):
    if result.is_error:
        raise RuntimeError(f"tool error: {result.content}")
    if result.structured_content is not None:
        return result.structured_content
    return json.loads(result.content[0].text)


async def expect_error(session, tool, arguments):
    """The error a call gets: a protocol error (MCPError, with its code and data) or,
    as the SDK answers arguments that fail the tool's schema, a tool result flagged as
    an error."""
    try:
        result = await session.call_tool(tool, arguments)
    except MCPError as e:
        return {"code": e.code, "field": (e.data or {}).get("field"), "message": e.message}
    if result.is_error:
        return {"code": None, "field": None, "message": " ".join(c.text for c in result.content)}
    raise AssertionError(f"{tool}({arguments}) did not fail: {result}")


def server_pids():
    """The `supervise` processes of this run folder (the client started one)."""
    pids = []
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        try:
            with open(f"/proc/{pid}/cmdline", "rb") as f:
                argv = f.read().split(b"\0")
        except OSError:
            continue
        if b"supervise" in argv and RUN.encode() in argv:
            pids.append(int(pid))
    return pids


def params():
    return StdioServerParameters(command=EXE, args=["supervise", "--run", RUN])


STATE = {}


async def first_session():
    errors = STATE["errors"] = {}
    async with stdio_client(params()) as (read, write):
        async with ClientSession(read, write) as session:
            await session.initialize()
            tools = {t.name for t in (await session.list_tools()).tools}
            missing = {"init", "plan", "start", "wait", "repair", "jobs", "job", "cancel", "log"} - tools
            assert not missing, f"tools missing: {missing}"
            bad = dict(SPEC, train=dict(SPEC["train"], epochs=0))
            errors["bad_spec"] = await expect_error(session, "init", {"spec": bad})
            reply(await session.call_tool("init", {"spec": SPEC}))
            errors["unknown_skill"] = await expect_error(session, "plan", {"boundary": "r1/grasp"})
            errors["malformed"] = await expect_error(session, "plan", {"boundary": 5})
            errors["unknown_job"] = await expect_error(session, "job", {"id": 999})
            plan = reply(await session.call_tool("start", {"boundary": "r1/eval"}))
            assert plan["running"], plan
            # Wait for the training job, then kill the server (SIGKILL) under the client.
            deadline = time.time() + 600
            while True:
                jobs = reply(await session.call_tool("jobs", {}))["jobs"]
                train = [j for j in jobs if j["skill"] == "train" and j["state"] == "running"]
                if train:
                    break
                assert time.time() < deadline, jobs
                await asyncio.sleep(0.1)
            STATE["train"] = train[0]["id"]
            for pid in server_pids():
                os.kill(pid, signal.SIGKILL)


async def second_session():
    progress = []

    async def on_progress(done, total, message):
        progress.append(message)

    async with stdio_client(params()) as (read, write):
        async with ClientSession(read, write) as session:
            await session.initialize()
            # No boundary: the workflow's goal (the comparison after its last round).
            reply(await session.call_tool("start", {}))
            done = reply(await session.call_tool("wait", {"timeout_s": 900}, progress_callback=on_progress))
            assert done["state"] == "done", done
            jobs = reply(await session.call_tool("jobs", {}))["jobs"]
            resources = (await session.list_resources()).resources
            reports = {}
            for name in ("eval", "r1/eval", "compare"):
                path = os.path.join(os.path.abspath(RUN), name, "report.json")
                found = [r for r in resources if str(r.uri) == f"file://{path}"]
                assert found, [str(r.uri) for r in resources]
                reports[name] = json.loads((await session.read_resource(found[0].uri)).contents[0].text)
            assert len(reports["compare"]["reports"][0]["rounds"]) == 2, reports["compare"]
            del reports["compare"]
            log = await session.call_tool("log", {"id": jobs[-1]["id"]})
            assert "job-exec: exit code 0" in log.content[0].text, log
            return jobs, reports, progress


async def main():
    try:
        await first_session()
    except AssertionError:
        raise
    except BaseException:  # the killed server's streams close under the client
        if "train" not in STATE:
            raise
    errors, train_id = STATE["errors"], STATE["train"]
    jobs, reports, progress = await second_session()
    out = {
        "errors": errors,
        "killed_during_job": train_id,
        "jobs": [{"id": j["id"], "skill": j["skill"], "state": j["state"]} for j in jobs],
        "reports": {
            "r0": {"trials": reports["eval"]["trials"], "tasks": reports["eval"]["tasks"]},
            "r1": {"trials": reports["r1/eval"]["trials"], "tasks": reports["r1/eval"]["tasks"]},
        },
        "progress": progress,
    }
    print(json.dumps(out))


async def over_http(url, token):
    from mcp.client.streamable_http import streamable_http_client
    from mcp.shared._httpx_utils import create_mcp_http_client

    async def plan(headers):
        async with create_mcp_http_client(headers=headers) as client:
            async with streamable_http_client(url, http_client=client) as streams:
                async with ClientSession(streams[0], streams[1]) as session:
                    await session.initialize()
                    return reply(await session.call_tool("plan", {"boundary": "eval"}))

    try:
        await plan({"Authorization": "Bearer not-the-token"})
        refused = False
    except BaseException:  # the 401 fails the initialize request
        refused = True
    assert refused, "a client with a wrong token was served"
    print(json.dumps(await plan({"Authorization": f"Bearer {token}"})))


if sys.argv[1] == "--http":
    asyncio.run(over_http(sys.argv[2], sys.argv[3]))
else:
    asyncio.run(main())
