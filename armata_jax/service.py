"""``armata serve``: plans over HTTP from a warm process.

A long-lived process whose programs are compiled once answers PROBLEM.md's
JSON over HTTP, so that a re-planning loop pays milliseconds per call rather
than a process start. Built on Starlette (the ASGI toolkit FastAPI is built
on, small and well kept) served by uvicorn: the bodies are PROBLEM.md's
formats, validated by :mod:`armata_jax.io` as the command line validates
files, so no schema layer is needed, and the OpenAPI document is written
out here.

Endpoints:

- ``GET /health``: 200 ``{"status": "ok", ...}`` once the sizes of ``--warm``
  are compiled, 503 ``{"status": "warming"}`` before;
- ``POST /solve``: one instance (PROBLEM.md's JSON) with optional
  ``"method"`` (``armata solve --method``'s grammar) and ``"seed"``; answers
  ``{"routes", "cost", "makespan", "seconds", "method"}``;
- ``POST /replan``: ``{"map", "plan", "at", "add", "method", "seed"}``;
  answers ``{"plan", "executed", "mission_cost", "mission_makespan", "map",
  "seconds", "method"}`` as ``armata replan`` computes them (the new map keeps
  the objective, and under ``"makespan"`` the agents' ready times;
  ``mission_makespan`` is null under ``"sum"``, whose maps keep no clock);
- ``GET /methods``: the grammar, the default method and the limits;
- ``GET /openapi.json``: the OpenAPI 3.1 document.

One thread runs every solve (:class:`Engine`): requests that share a method
and a shape bucket (:mod:`armata_jax.buckets`) and draw nothing are solved
as one batch, so throughput grows with the clients. A batch is a power of two
maps (padded by repeating one; a budgeted batch by taking fewer), so that a
few programs serve every burst. A budget (``+refine@S``) is per map, so each
map of a batch gets its ``S`` core-seconds. Bad input
gets a 4xx with the one-line message the command line prints, as
``{"error": ...}``; a solve that fails answers 500 and the server goes on.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import dataclasses
import functools
import json
import logging
import math
import queue
import re
import threading
import time
from concurrent.futures import Future
from typing import Any, Callable

import numpy as np

from armata_jax import io

log = logging.getLogger("armata_jax.service")

DEFAULT_METHOD = "greedy"
SIZE = re.compile(r"^([1-9][0-9]*)x([1-9][0-9]*)$")


@dataclasses.dataclass(frozen=True)
class Limits:
    """What one request may ask for.

    Attributes:
      max_body_bytes: a larger body answers 413 before it is read in full.
      max_areas, max_agents: a larger map answers 413.
      timeout: seconds a request waits for its plan before a 504; a budget
        (``+refine@S``) above it answers 400.
      max_queue: requests waiting for the engine; more answer 503.
      max_batch: maps solved at once.
      warm_batch: with ``--warm``, the batches of 1, 2, 4, ... up to this
        many maps are compiled before ``/health`` answers 200.
    """

    max_body_bytes: int = 4 * 1024 * 1024
    max_areas: int = 1000
    max_agents: int = 100
    timeout: float = 30.0
    max_queue: int = 256
    max_batch: int = 32
    warm_batch: int = 8

    def as_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


class RequestError(Exception):
    """A request refused: answered ``status`` with ``{"error": message}``."""

    def __init__(self, message: str, status: int = 400):
        super().__init__(message)
        self.status = status


def parse_sizes(text: str | None) -> list[tuple[int, int]]:
    """``"5x40,8x72"`` as ``[(5, 40), (8, 72)]`` (M agents x N areas); ``ValueError`` otherwise."""
    if not text:
        return []
    sizes = []
    for item in text.split(","):
        match = SIZE.match(item.strip())
        if match is None:
            raise ValueError(f"size {item.strip()!r} is not MxN (agents x areas, e.g. 8x72)")
        sizes.append((int(match.group(1)), int(match.group(2))))
    return sizes


# --------------------------------------------------------------------- the engine


@dataclasses.dataclass
class _Job:
    """One request's work: ``kind`` "solve" (``instance``), "replan" (``args``)
    or "warm" (``instance``: a batch to compile for)."""

    kind: str
    method: Any  # pipeline.Method
    seed: int
    instance: Any = None
    args: dict | None = None
    future: Future = dataclasses.field(default_factory=Future)

    def batch_key(self) -> tuple | None:
        """Jobs with one key are solved as one batch (None: alone)."""
        if self.kind != "solve" or self.method.draws or self.method.kind in ("solver", "exact"):
            return None
        from armata_jax import buckets

        return self.method.name, self.instance.objective, buckets.bucket(*buckets.shape(self.instance))


class Engine:
    """The thread that runs every solve, batching compatible requests.

    ``model``: ``(variables, config)`` of maps under ``"sum"``;
    ``makespan_model``: of maps under ``"makespan"`` (None: the shipped
    model of that objective, ``inference.shipped_model``, loaded when first needed); ``threads``: the host threads
    a batch is split over (None: see :func:`create_app`).
    """

    def __init__(self, model: Any, limits: Limits, threads: int | None = None, makespan_model: Any = None):
        self.model, self.limits, self.threads = model, limits, threads
        self.makespan_model = makespan_model
        self._queue: queue.Queue[_Job | None] = queue.Queue(maxsize=limits.max_queue)
        self._thread = threading.Thread(target=self._loop, name="armata-engine", daemon=True)
        self.ready = threading.Event()
        self.warm_error: str | None = None
        self.solved = 0  # requests answered
        # Requests being read and checked, not yet queued (the event loop's count): while some are,
        # the engine waits up to ``gather`` seconds for them to join its batch. A lone client waits never.
        self.arriving = 0
        self.gather = 0.002
        self.batches = 0  # solves they took

    def start(self, warm: list[tuple[int, int]], method) -> None:
        self._thread.start()
        threading.Thread(target=self._warm, args=(warm, method), name="armata-warm", daemon=True).start()

    def _warm(self, sizes: list[tuple[int, int]], method) -> None:
        from armata_jax import api

        try:
            for m, n in sizes:
                maps = api.generate(num_agents=m, num_areas=n, count=self.limits.warm_batch, seed=0)
                self.submit(_Job("warm", method, 0, instance=maps)).result()
        except Exception as err:  # reported by /health; the server still answers
            self.warm_error = f"warming failed: {err}"
            log.error(self.warm_error)
        self.ready.set()

    def submit(self, job: _Job) -> Future:
        """Queue ``job``; ``RequestError`` 503 when the queue is full."""
        try:
            self._queue.put_nowait(job)
        except queue.Full:
            raise RequestError(f"the server is busy ({self.limits.max_queue} requests waiting); retry", 503) \
                from None
        return job.future

    def stop(self) -> None:
        """Finish the queued jobs, then end the thread."""
        self._queue.put(None)
        self._thread.join()

    def _loop(self) -> None:
        pending: collections.deque[_Job] = collections.deque()  # taken off the queue, not yet run
        stopping = False
        while True:
            if not pending:
                if stopping:
                    return
                pending.append(self._queue.get())
            deadline = time.perf_counter() + self.gather
            while len(pending) < self.limits.max_queue:  # everything waiting, in order
                try:
                    pending.append(self._queue.get_nowait())
                except queue.Empty:
                    wait = deadline - time.perf_counter()
                    if self.arriving <= 0 or wait <= 0:
                        break
                    try:
                        pending.append(self._queue.get(timeout=wait))
                    except queue.Empty:
                        break
            if None in pending:  # stop: the jobs already queued are still run
                stopping = True
                pending = collections.deque(j for j in pending if j is not None)
                continue
            batch = [pending.popleft()]
            key = batch[0].batch_key()
            if key is not None:
                others: collections.deque[_Job] = collections.deque()
                while pending and len(batch) < self.limits.max_batch:
                    job = pending.popleft()
                    (batch if job.batch_key() == key else others).append(job)
                if batch[0].method.budgeted:
                    # A power of two maps without padding: a budget is spent per map, so a budgeted
                    # batch is not padded, and a few programs still serve every burst.
                    keep = 1 << (len(batch).bit_length() - 1)
                    others.extendleft(reversed(batch[keep:]))
                    batch = batch[:keep]
                others.extend(pending)
                pending = others
            live = [j for j in batch if j.future.set_running_or_notify_cancel()]
            if live:
                self._run(live)

    def _run(self, jobs: list[_Job]) -> None:
        try:
            kind = jobs[0].kind
            results = self._replan(jobs[0]) if kind == "replan" else self._warm_up(jobs[0]) if kind == "warm" \
                else self._solve(jobs)
        except Exception as err:  # noqa: BLE001 - a failed solve answers 500; the server goes on
            for job in jobs:
                job.future.set_exception(err)
            return
        for job, result in zip(jobs, results):
            job.future.set_result(result)
        if jobs[0].kind != "warm":
            self.solved += len(jobs)
            self.batches += 1

    def model_for(self, objective: str) -> Any:
        """The model that plans maps under ``objective``."""
        if objective == "sum":
            return self.model
        if self.makespan_model is None:
            from armata_jax import inference

            return inference.shipped(objective)
        return self.makespan_model

    def _warm_up(self, job: _Job) -> list[None]:
        """Solve batches of 1, 2, 4, ... of ``job.instance``'s maps: one program per batch a burst meets."""
        count, total = 1, int(job.instance.half_sizes.shape[0])
        while count <= total:
            self._solve([_Job("solve", job.method, 0, instance=_take(job.instance, b)) for b in range(count)])
            count *= 2
        return [None]

    def _solve(self, jobs: list[_Job]) -> list[dict]:
        from armata_jax import api

        maps = [job.instance for job in jobs]
        method = jobs[0].method
        if not method.budgeted:  # a power of two maps, the last repeated: a few programs serve every burst
            maps += maps[-1:] * (batch_size(len(maps)) - len(maps))
        # A search's budget is core-seconds per map, so a budgeted batch takes every core; a decode leaves
        # the other cores to the requests' parsing.
        threads = None if method.budgeted and self.threads is None else self.threads or 1
        model = self.model_for(maps[0].objective) if method.kind == "model" else None
        solved = api.solve(_stack(maps), method, model=model, key=jobs[0].seed, threads=threads)
        m = int(jobs[0].instance.agents.shape[0])
        out = []
        for b in range(len(jobs)):
            plan = io.solution_json(_take(solved.solution, b), float(solved.cost[b]), float(solved.makespan[b]), m)
            plan.update(seconds=float(solved.seconds[b]), method=jobs[0].method.name)
            out.append(plan)
        return out

    def _replan(self, job: _Job) -> list[dict]:
        import jax

        from armata_jax import replan

        a = job.args
        result = replan.replan(job.instance, a["plan"], a["at"], a["arrived"], job.method,
                               model=self.model_for(job.instance.objective) if job.method.kind == "model" else None,
                               key=jax.random.PRNGKey(job.seed))
        cut = result.split
        out: dict[str, Any] = {
            "executed": {"cost": cut.executed_cost, "per_agent": np.asarray(cut.executed, np.float64).tolist(),
                         "finished": [list(map(int, f)) for f in cut.finished]},
            "left": np.asarray(cut.left, np.int64).tolist(),
            "arrived": cut.num_arrived,
            "cost": float(result.cost),
            "mission_cost": float(result.mission_cost),
            "mission_makespan": float(result.mission_makespan) if cut.instance.objective == "makespan" else None,
            "seconds": float(result.seconds),
            "method": job.method.name,
            "map": None, "plan": None,
        }
        if result.solution is not None:
            from armata_jax import api

            cost, span = (float(x) for x in api.score(cut.instance, result.solution))
            out["map"] = io.instance_json(cut.instance)
            out["plan"] = io.solution_json(result.solution, cost, span, int(cut.instance.agents.shape[0]))
        return [out]


def batch_size(count: int) -> int:
    """The batch ``count`` maps are solved in: the next power of two."""
    return 1 << max(0, int(count) - 1).bit_length()


def _take(tree: Any, i: int) -> Any:
    import jax

    return jax.tree_util.tree_map(lambda x: np.asarray(x)[i], tree)


def _stack(instances: list) -> Any:
    import jax

    return jax.tree_util.tree_map(lambda *xs: np.stack([np.asarray(x) for x in xs]), *instances)


# ------------------------------------------------------------------ the requests


def _no_constant(name: str) -> Any:
    raise RequestError(f"invalid JSON: {name} is not a JSON number")


def decode_body(body: bytes) -> Any:
    """The JSON of a request body; ``RequestError`` naming what is wrong."""
    if not body.strip():
        raise RequestError("empty body: send one JSON object")
    try:
        return json.loads(body, parse_constant=_no_constant)
    except UnicodeDecodeError as e:
        raise RequestError(f"the body is not UTF-8 JSON ({e.reason})") from None
    except json.JSONDecodeError as e:
        raise RequestError(f"invalid JSON ({e})") from None
    except RecursionError:
        raise RequestError("invalid JSON (arrays nested too deeply)") from None


def parse_method(text: Any, timeout: float) -> Any:
    """The ``pipeline.Method`` of a request's ``"method"``; ``RequestError`` otherwise."""
    if not isinstance(text, str):  # before the cache: a list or an object cannot be a key
        raise RequestError(f"method must be a string, got {_json_type(text)}")
    return _parse_method(text, timeout)


@functools.lru_cache(maxsize=256)
def _parse_method(text: str, timeout: float) -> Any:
    from armata_jax import pipeline

    try:
        method = pipeline.parse_method(text)
    except ValueError as e:
        raise RequestError(str(e)) from None
    budget = method.refine.seconds if method.refine is not None else None
    if method.kind == "solver":
        budget = method.seconds + (budget or 0.0)
    if budget is not None and budget > timeout:
        raise RequestError(f"method {text!r} asks for {budget:g} s per map, more than the server's "
                           f"{timeout:g} s timeout")
    return method


def _seed(value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value < 2**32:
        raise RequestError(f"seed must be an integer in [0, 2**32), got {str(value)[:40]}")
    return value


def _check_size(data: dict, limits: Limits, what: str = "the map") -> None:
    """Refuse a map over the limits before validating it (validation grows with n**2)."""
    for key, cap in (("centers", limits.max_areas), ("half_sizes", limits.max_areas),
                     ("agents", limits.max_agents)):
        value = data.get(key)
        if isinstance(value, list) and len(value) > cap:
            raise RequestError(f"{what} has {len(value)} {key}; this server takes at most {cap}", 413)


def _instance(data: Any, limits: Limits, what: str = "the map") -> Any:
    if not isinstance(data, dict):
        raise RequestError(f"{what} must be a JSON object, got {_json_type(data)}")
    _check_size(data, limits, what)
    try:
        return io.instance_from_json(data, host=True)
    except io.InvalidInputError as e:
        raise RequestError(_one_line(e)) from None


def _json_type(value: Any) -> str:
    return {list: "an array", str: "a string", bool: "a boolean", type(None): "null",
            int: "a number", float: "a number"}.get(type(value), type(value).__name__)


def _one_line(message: Any) -> str:
    return " ".join(str(message).split())


def solve_job(data: Any, limits: Limits, default: str) -> _Job:
    """A ``POST /solve`` body as a job."""
    if not isinstance(data, dict):
        raise RequestError(f"the body must be a JSON object (one instance), got {_json_type(data)}")
    data = dict(data)
    method = parse_method(data.pop("method", default), limits.timeout)
    seed = _seed(data.pop("seed", 0))
    return _Job("solve", method, seed, instance=_instance(data, limits))


REPLAN_KEYS = ("map", "plan", "at", "add", "method", "seed")


def replan_job(data: Any, limits: Limits, default: str) -> _Job:
    """A ``POST /replan`` body as a job."""
    if not isinstance(data, dict):
        raise RequestError(f"the body must be a JSON object, got {_json_type(data)}")
    unknown = sorted(set(data) - set(REPLAN_KEYS))
    if unknown:
        raise RequestError(f"unknown key(s) {', '.join(unknown)} (allowed: {', '.join(REPLAN_KEYS)})")
    missing = [k for k in ("map", "plan", "at") if k not in data]
    if missing:
        raise RequestError(f"missing key(s) {', '.join(missing)}")
    method = parse_method(data.get("method", default), limits.timeout)
    seed = _seed(data.get("seed", 0))
    instance = _instance(data["map"], limits)
    at = data["at"]
    if isinstance(at, bool) or not isinstance(at, (int, float)) or not math.isfinite(at) or at < 0:
        raise RequestError(f"at must be a finite number >= 0, got {str(at)[:40]}")
    arrived = None
    try:
        plan, _ = io.solution_from_json(data["plan"], int(instance.agents.shape[0]))
        io.validate_solutions(_stack([instance]), _stack([plan]))
        if data.get("add") is not None:
            if not isinstance(data["add"], dict):
                raise RequestError(f"add must be a JSON object, got {_json_type(data['add'])}")
            _check_size(data["add"], limits, "add")
            arrived = io.areas_from_json(data["add"])
    except io.InvalidInputError as e:
        raise RequestError(_one_line(e)) from None
    return _Job("replan", method, seed, instance=instance, args={"plan": plan, "at": float(at), "arrived": arrived})


# ---------------------------------------------------------------------- the app


def openapi(limits: Limits) -> dict[str, Any]:
    """The service's OpenAPI 3.1 document."""
    num = {"type": "number"}
    pair = {"type": "array", "items": num, "minItems": 2, "maxItems": 2}
    instance = {
        "type": "object", "required": ["agents", "centers", "half_sizes"],
        "properties": {
            "agents": {"type": "array", "items": pair, "maxItems": limits.max_agents},
            "centers": {"type": "array", "items": pair, "maxItems": limits.max_areas},
            "half_sizes": {"type": "array", "items": num, "maxItems": limits.max_areas},
            "swath": num, "return_to_start": {"type": "boolean"},
            "homes": {"type": "array", "items": pair},
            "objective": {"type": "string", "enum": ["sum", "makespan"]},
            "ready": {"type": "array", "items": {"type": "number", "minimum": 0}, "maxItems": limits.max_agents},
        },
    }
    routes = {"type": "array", "items": {"type": "array", "items": {
        "type": "array", "items": {"type": "integer"}, "minItems": 3, "maxItems": 3}}}
    plan = {"type": "object", "required": ["routes"],
            "properties": {"routes": routes, "cost": num, "makespan": num}}
    extra = {"method": {"type": "string", "description": "armata solve --method's grammar (GET /methods)"},
             "seed": {"type": "integer", "minimum": 0}}
    error = {"description": "refused", "content": {"application/json": {"schema": {
        "type": "object", "properties": {"error": {"type": "string"}}}}}}
    refusals = {"400": error, "413": error, "500": error, "503": error, "504": error}

    def post(summary, body, answer):
        return {"post": {"summary": summary,
                         "requestBody": {"required": True, "content": {"application/json": {"schema": body}}},
                         "responses": {"200": {"description": "done", "content": {
                             "application/json": {"schema": answer}}}, **refusals}}}

    solved = {"type": "object", "properties": {**plan["properties"], "seconds": num, "method": {"type": "string"}}}
    replanned = {"type": "object", "properties": {
        "plan": {"oneOf": [plan, {"type": "null"}]}, "map": {"oneOf": [instance, {"type": "null"}]},
        "executed": {"type": "object"}, "mission_cost": num, "mission_makespan": {"oneOf": [num, {"type": "null"}]},
        "cost": num, "seconds": num,
        "method": {"type": "string"}}}
    replan_body = {"type": "object", "required": ["map", "plan", "at"], "properties": {
        "map": instance, "plan": plan, "at": {"type": "number", "minimum": 0},
        "add": {"type": "object", "properties": {"centers": instance["properties"]["centers"],
                                                 "half_sizes": instance["properties"]["half_sizes"]}},
        **extra}}
    info = {"get": {"summary": "", "responses": {"200": {"description": "ok"}}}}
    return {
        "openapi": "3.1.0",
        "info": {"title": "armata serve", "version": _version(),
                 "description": "Multi-agent area-coverage plans (PROBLEM.md's formats)."},
        "paths": {
            "/solve": post("Plan one map", {**instance, "properties": {**instance["properties"], **extra}}, solved),
            "/replan": post("Re-make a plan mid-mission", replan_body, replanned),
            "/health": {"get": {"summary": "200 once warm, 503 before",
                                "responses": {"200": {"description": "ready"}, "503": {"description": "warming"}}}},
            "/methods": {**info, "get": {**info["get"], "summary": "The method grammar and the limits"}},
        },
    }


def _version() -> str:
    from armata_jax import __version__

    return __version__


def create_app(model: Any, *, method: str = DEFAULT_METHOD, warm: list[tuple[int, int]] | None = None,
               limits: Limits | None = None, threads: int | None = None, makespan_model: Any = None) -> Any:
    """The ASGI app (Starlette) serving ``model`` (``(variables, config)``)
    for maps under ``"sum"`` and ``makespan_model`` (None: the shipped one)
    for maps under ``"makespan"``.

    ``method``: the default of requests without one (``ValueError`` when it
    does not parse); ``warm``: ``(m, n)`` sizes compiled before ``/health``
    answers 200; ``threads``: the host threads a batch is split over (None:
    one for a decode, which leaves the other cores to the requests' parsing
    and answers: on 2 cores that serves 8 clients faster than splitting;
    every core for a budgeted search, whose budget is per map).
    """
    from starlette.applications import Starlette
    from starlette.requests import Request
    from starlette.responses import JSONResponse
    from starlette.routing import Route

    limits = limits or Limits()
    try:
        default = parse_method(method, limits.timeout)
    except RequestError as e:
        raise ValueError(str(e)) from None
    engine = Engine(model, limits, threads, makespan_model)

    def refuse(message: str, status: int) -> JSONResponse:
        return JSONResponse({"error": _one_line(message)}, status_code=status)

    async def read(request: Request) -> Any:
        length = request.headers.get("content-length")
        if length is not None and length.isdigit() and int(length) > limits.max_body_bytes:
            raise RequestError(f"the body has {int(length)} bytes; this server takes at most "
                               f"{limits.max_body_bytes}", 413)
        chunks, size = [], 0
        async for chunk in request.stream():
            size += len(chunk)
            if size > limits.max_body_bytes:
                raise RequestError(f"the body is over {limits.max_body_bytes} bytes, this server's limit", 413)
            chunks.append(chunk)
        return decode_body(b"".join(chunks))

    def endpoint(make_job: Callable[[Any, Limits, str], _Job]):
        async def handle(request: Request) -> JSONResponse:
            engine.arriving += 1
            try:
                try:
                    job = make_job(await read(request), limits, method)
                    future = engine.submit(job)
                finally:
                    engine.arriving -= 1
                result = await asyncio.wait_for(asyncio.wrap_future(future), limits.timeout)
            except RequestError as e:
                return refuse(str(e), e.status)
            except asyncio.TimeoutError:
                return refuse(f"no plan within the server's {limits.timeout:g} s timeout", 504)
            except (io.InvalidInputError, ValueError) as e:  # what the solve path refuses
                return refuse(str(e), 400)
            except Exception as e:  # noqa: BLE001 - never a traceback, never a dead server
                log.exception("solve failed")
                return refuse(f"internal error: {type(e).__name__}: {e}", 500)
            return JSONResponse(result)

        return handle

    async def health(request: Request) -> JSONResponse:
        body = {"status": "ok" if engine.ready.is_set() else "warming",
                "warm": [f"{m}x{n}" for m, n in warm or []], "method": default.name,
                "solved": engine.solved, "batches": engine.batches}
        if engine.warm_error:
            body["warning"] = engine.warm_error
        return JSONResponse(body, status_code=200 if engine.ready.is_set() else 503)

    async def methods(request: Request) -> JSONResponse:
        from armata_jax import pipeline

        return JSONResponse({"default": default.name, "usage": _one_line(pipeline.usage()),
                             "limits": limits.as_json()})

    async def schema(request: Request) -> JSONResponse:
        return JSONResponse(openapi(limits))

    @contextlib.asynccontextmanager
    async def lifespan(app):
        engine.start(warm or [], default)
        yield
        await asyncio.get_running_loop().run_in_executor(None, engine.stop)

    app = Starlette(routes=[
        Route("/solve", endpoint(solve_job), methods=["POST"]),
        Route("/replan", endpoint(replan_job), methods=["POST"]),
        Route("/health", health, methods=["GET"]),
        Route("/methods", methods, methods=["GET"]),
        Route("/openapi.json", schema, methods=["GET"]),
    ], lifespan=lifespan)
    app.state.engine = engine
    return app


def _server_class():
    import signal

    import uvicorn

    class Server(uvicorn.Server):
        """uvicorn's server, but a SIGTERM ends it with status 0: uvicorn raises
        the signal again once it has stopped, which kills the process with it."""

        @contextlib.contextmanager
        def capture_signals(self):
            if threading.current_thread() is not threading.main_thread():
                yield
                return
            previous = {s: signal.signal(s, self.handle_exit) for s in (signal.SIGINT, signal.SIGTERM)}
            try:
                yield
            finally:
                for s, handler in previous.items():
                    signal.signal(s, handler)

    return Server


def serve(model: Any, *, host: str = "127.0.0.1", port: int = 8000, method: str = DEFAULT_METHOD,
          warm: list[tuple[int, int]] | None = None, limits: Limits | None = None,
          on_listen: Callable[[str], None] | None = None, makespan_model: Any = None) -> None:
    """Serve until SIGINT or SIGTERM, which finish the requests in flight, refuse new ones and return.

    ``port`` 0 takes a free port; ``on_listen(url)`` is called with the address once it listens.
    """
    import socket

    import uvicorn

    _Server = _server_class()
    limits = limits or Limits()
    app = create_app(model, method=method, warm=warm, limits=limits, makespan_model=makespan_model)
    sock = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.bind((host, port))
    sock.listen(2048)  # connections wait in the backlog until the server takes them
    config = uvicorn.Config(app, log_level="warning", timeout_graceful_shutdown=math.ceil(limits.timeout) + 5,
                            access_log=False)
    server = _Server(config)
    if on_listen is not None:
        bound = sock.getsockname()[1]
        on_listen(f"http://{host}:{bound}")
    server.run(sockets=[sock])
