"""``armata serve``: a real server on 127.0.0.1, real HTTP requests.

Every plan the server gives is checked against the independent cost of
tests/reference.py and against ``armata_jax.solve`` on the same map.
"""

import http.client
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time

import jax
import numpy as np
import pytest

import armata_jax as aj
from armata_jax import io, problem, replan, service
from tests import reference

pytestmark = pytest.mark.slow
START_SECONDS = 600  # a cold compilation cache on a busy 2-core machine


class Server:
    """``armata serve`` in a subprocess, on a free port."""

    def __init__(self, *args: str):
        self.proc = subprocess.Popen([sys.executable, "-m", "armata_jax", "serve", "--port", "0", *args],
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        line = self.proc.stdout.readline()
        assert "listening on http://127.0.0.1:" in line, line + self.proc.stdout.read()
        self.port = int(line.split("http://127.0.0.1:")[1].split()[0])
        self.output: list[str] = []
        threading.Thread(target=lambda: self.output.extend(self.proc.stdout), daemon=True).start()
        deadline = time.monotonic() + START_SECONDS
        while True:
            try:
                status, body = self.get("/health")
                if status == 200:
                    break
                assert status == 503 and body["status"] == "warming"
            except ConnectionError:
                pass
            assert self.proc.poll() is None, "".join(self.output)
            assert time.monotonic() < deadline, "the server did not get warm"
            time.sleep(0.2)

    def request(self, method: str, path: str, body: bytes | None = None) -> tuple[int, dict]:
        conn = http.client.HTTPConnection("127.0.0.1", self.port, timeout=120)
        try:
            conn.request(method, path, body, {"Content-Type": "application/json"} if body is not None else {})
            response = conn.getresponse()
            return response.status, json.loads(response.read())
        finally:
            conn.close()

    def get(self, path: str) -> tuple[int, dict]:
        return self.request("GET", path)

    def post(self, path: str, data) -> tuple[int, dict]:
        return self.request("POST", path, data if isinstance(data, bytes) else json.dumps(data).encode())

    def rss_kib(self) -> int:
        with open(f"/proc/{self.proc.pid}/status") as f:
            return int(next(line for line in f if line.startswith("VmRSS:")).split()[1])

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        return self.proc.wait(timeout=120)


@pytest.fixture(scope="module")
def server():
    s = Server("--warm", "5x40")
    yield s
    assert s.stop() == 0


def _map_json(instance) -> dict:
    return io.instance_json(instance)


def _one(m: int, n: int, seed: int):
    return jax.tree_util.tree_map(lambda x: x[0], aj.generate(num_agents=m, num_areas=n, seed=seed))


def _check_plan(instance, answer: dict, method: str = "greedy") -> None:
    """The answer is a valid plan whose cost is the reference's and ``aj.solve``'s plan."""
    m = int(instance.agents.shape[0])
    solution = io.routes_to_solution(answer["routes"])
    io.validate_solutions(instance, solution)
    costs = reference.instance_costs(instance, solution)
    assert answer["cost"] == pytest.approx(costs.sum(), rel=1e-5)
    assert answer["makespan"] == pytest.approx(reference.instance_makespan(instance, solution), rel=1e-5)
    assert answer["method"] == method and answer["seconds"] > 0
    expected = aj.solve(instance, method)
    assert answer["routes"] == io.solution_to_routes(expected.solution, m)
    assert answer["cost"] == pytest.approx(float(expected.cost), rel=1e-6)


@pytest.mark.parametrize("m, n, method", [(5, 40, "greedy"), (5, 37, "greedy"), (3, 20, "augment:8"),
                                          (4, 30, "greedy+refine:3"), (5, 40, "heuristic:nearest")])
def test_solve_gives_the_plan_of_aj_solve(server, m, n, method):
    instance = _one(m, n, seed=m * 100 + n)
    status, answer = server.post("/solve", {**_map_json(instance), "method": method})
    assert status == 200, answer
    _check_plan(instance, answer, method)


@pytest.mark.parametrize("method", ["greedy", "augment:8+refine:3"])
def test_a_makespan_map_is_solved_under_it(server, method):
    """The map's objective and ready reach the plan: the makespan model's, ranked by makespan."""
    instance = problem.with_objective(_one(4, 30, seed=7), "makespan").replace(
        ready=np.array([0.0, 0.4, 0.1, 0.0], np.float32))
    status, answer = server.post("/solve", {**_map_json(instance), "method": method})
    assert status == 200, answer
    _check_plan(instance, answer, method)  # aj.solve's plan of the map under its objective


def test_default_method_and_seed(server):
    instance = _one(5, 40, seed=7)
    status, answer = server.post("/solve", _map_json(instance))
    assert status == 200 and answer["method"] == "greedy"
    _check_plan(instance, answer)
    status, drawn = server.post("/solve", {**_map_json(instance), "method": "sample:4", "seed": 3})
    assert status == 200
    expected = aj.solve(instance, "sample:4", key=3)
    assert drawn["routes"] == io.solution_to_routes(expected.solution, 5)


def test_concurrent_clients_get_their_own_plans(server):
    instances = [_one(5, 40, seed=1000 + i) for i in range(8)]
    answers: dict[int, list] = {i: [] for i in range(8)}

    def client(i):
        for _ in range(4):
            answers[i].append(server.post("/solve", _map_json(instances[i])))

    threads = [threading.Thread(target=client, args=(i,)) for i in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for i, got in answers.items():
        assert [status for status, _ in got] == [200] * 4
        assert all(answer["routes"] == got[0][1]["routes"] for _, answer in got)
        _check_plan(instances[i], got[0][1])


def _free_spot(instance, r: float) -> list[float]:
    """A centre where a square of half size ``r`` overlaps no area of the map."""
    centers, half = np.asarray(instance.centers, np.float64), np.asarray(instance.half_sizes, np.float64)
    for x in np.linspace(r + 0.01, 1 - r - 0.01, 40):
        for y in np.linspace(r + 0.01, 1 - r - 0.01, 40):
            gap = np.maximum(np.abs(centers[:, 0] - x), np.abs(centers[:, 1] - y)) - half - r
            if np.all(gap > 0.01):
                return [float(x), float(y)]
    raise AssertionError("the map has no room left")


def test_replan_is_armata_replans(server):
    instance = _one(5, 40, seed=11)
    plan = aj.solve(instance)
    plan_json = io.solution_json(plan.solution, float(plan.cost), float(plan.makespan), 5)
    add = {"centers": [_free_spot(instance, 0.01)], "half_sizes": [0.01]}
    status, answer = server.post("/replan", {"map": _map_json(instance), "plan": plan_json, "at": 1.5, "add": add})
    assert status == 200, answer
    expected = replan.replan(instance, plan.solution, 1.5, (np.array(add["centers"]), np.array(add["half_sizes"])))
    assert answer["mission_cost"] == pytest.approx(expected.mission_cost, rel=1e-6)
    assert answer["executed"]["cost"] == pytest.approx(expected.split.executed_cost, rel=1e-9)
    new_map = io.instance_from_json(answer["map"])
    new_plan = io.routes_to_solution(answer["plan"]["routes"])
    assert answer["plan"]["routes"] == io.solution_to_routes(expected.solution, 5)
    io.validate_solutions(new_map, new_plan)
    assert answer["plan"]["cost"] == pytest.approx(reference.instance_costs(new_map, new_plan).sum(), rel=1e-5)
    assert answer["mission_cost"] == pytest.approx(answer["executed"]["cost"] + answer["plan"]["cost"], rel=1e-6)


def test_methods_and_openapi(server):
    status, methods = server.get("/methods")
    assert status == 200 and methods["default"] == "greedy"
    assert "augment:8" in methods["usage"] and "+refine@S" in methods["usage"]
    assert methods["limits"]["max_areas"] == service.Limits().max_areas
    status, schema = server.get("/openapi.json")
    assert status == 200 and schema["openapi"].startswith("3.")
    assert {"/solve", "/replan", "/health", "/methods"} <= set(schema["paths"])


def _raw(port: int, head: bytes, body_chunks) -> tuple[int, dict]:
    """Send ``head`` and then the body chunks on a raw socket, tolerating the
    server answering (and closing) before the body is sent in full."""
    with socket.create_connection(("127.0.0.1", port), timeout=60) as sock:
        try:
            sock.sendall(head)
            for chunk in body_chunks:
                sock.sendall(chunk)
        except (BrokenPipeError, ConnectionResetError):
            pass
        data = b""
        try:
            while b"\r\n\r\n" not in data or len(data) < data.index(b"\r\n\r\n") + 4 + _length(data):
                part = sock.recv(65536)
                if not part:
                    break
                data += part
        except ConnectionResetError:
            pass
    head_text, _, body = data.partition(b"\r\n\r\n")
    return int(head_text.split()[1]), json.loads(body[:_length(data)])


def _length(data: bytes) -> int:
    for line in data.split(b"\r\n\r\n")[0].split(b"\r\n"):
        if line.lower().startswith(b"content-length:"):
            return int(line.split(b":")[1])
    return 0


def test_hostile_requests_get_a_4xx_and_the_server_goes_on(server):
    good = _map_json(_one(5, 40, seed=3))
    text = json.dumps(good)
    overlapping = {**good, "centers": [good["centers"][0]] * 2 + good["centers"][2:]}
    cases = {
        "not JSON": b"this is not json",
        "empty body": b"",
        "a list": b"[1, 2, 3]",
        "NaN": text.replace(str(good["half_sizes"][0]), "NaN", 1).encode(),
        "overlapping areas": json.dumps(overlapping).encode(),
        "strings for numbers": json.dumps({**good, "half_sizes": [str(r) for r in good["half_sizes"]]}).encode(),
        "unknown method": json.dumps({**good, "method": "fastest:9"}).encode(),
        "a list for the method": json.dumps({**good, "method": ["greedy"]}).encode(),
        "deep nesting": b"[" * 100_000 + b"]" * 100_000,
        "too many areas": json.dumps({**good, "centers": [[0.5, 0.5]] * 1001, "half_sizes": [0.01] * 1001}).encode(),
    }
    for name, body in cases.items():
        status, answer = server.post("/solve", body)
        assert 400 <= status < 500, (name, status, answer)
        assert isinstance(answer["error"], str) and "\n" not in answer["error"] and "Traceback" not in answer["error"]
    assert "NaN" in server.post("/solve", cases["NaN"])[1]["error"]
    assert "overlap" in server.post("/solve", cases["overlapping areas"])[1]["error"]
    # A 64 MB body, refused from its Content-Length, and a million areas, refused as the body grows.
    size = 64 * 1024 * 1024
    head = f"POST /solve HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\nContent-Length: {size}\r\n\r\n"
    status, answer = _raw(server.port, head.encode(), (b" " * (1 << 20) for _ in range(64)))
    assert status == 413 and "body" in answer["error"]
    million = b'{"agents": [[0.5, 0.5]], "half_sizes": [0.001], "centers": [' + b"[0.5,0.5]," * 1_000_000 + b"[0.5,0.5]]}"
    chunked = b"POST /solve HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\nTransfer-Encoding: chunked\r\n\r\n"
    pieces = (f"{len(million[i:i + 65536]):x}\r\n".encode() + million[i:i + 65536] + b"\r\n"
              for i in range(0, len(million), 65536))
    status, answer = _raw(server.port, chunked, pieces)
    assert status == 413, answer
    status, answer = server.post("/solve", good)
    assert status == 200, answer


def test_bad_requests_do_not_grow_the_server(server):
    bodies = [b"nope", b"[]", b'{"agents": "x"}', b"[" * 5000 + b"]" * 5000,
              json.dumps({**_map_json(_one(5, 40, seed=3)), "method": "nope"}).encode()]
    conn = http.client.HTTPConnection("127.0.0.1", server.port, timeout=60)

    def burst(count):
        for k in range(count):
            conn.request("POST", "/solve", bodies[k % len(bodies)], {"Content-Type": "application/json"})
            response = conn.getresponse()
            response.read()
            assert response.status == 400

    burst(500)
    before = server.rss_kib()
    burst(3000)
    assert server.rss_kib() - before < 16 * 1024, "3000 bad requests grew the server by more than 16 MiB"
    conn.close()


def test_sigterm_finishes_the_request_in_flight_then_exits(tmp_path):
    s = Server("--timeout", "20")
    instance = _one(4, 24, seed=5)
    s.post("/solve", {**_map_json(instance), "method": "greedy+refine@0.01"})  # compiled before the clock runs
    got = {}

    def slow():
        got["answer"] = s.post("/solve", {**_map_json(instance), "method": "greedy+refine@3"})

    thread = threading.Thread(target=slow)
    thread.start()
    time.sleep(1.0)
    s.proc.send_signal(signal.SIGTERM)
    thread.join(timeout=60)
    status, answer = got["answer"]
    assert status == 200 and answer["seconds"] >= 2.0
    assert s.proc.wait(timeout=60) == 0
    with pytest.raises(ConnectionError):
        s.get("/health")


def test_budgets_above_the_timeout_and_bad_seeds_are_refused(server):
    body = _map_json(_one(5, 40, seed=3))
    status, answer = server.post("/solve", {**body, "method": "greedy+refine@1000"})
    assert status == 400 and "timeout" in answer["error"]
    for seed in (-1, 1.5, "7", True, 2**40):
        status, answer = server.post("/solve", {**body, "seed": seed})
        assert status == 400 and "seed" in answer["error"], seed


def test_sizes_and_batches():
    assert service.parse_sizes("5x40, 8x72") == [(5, 40), (8, 72)]
    for bad in ("5x", "x40", "5*40", "0x40", "5x40,"):
        with pytest.raises(ValueError, match="MxN"):
            service.parse_sizes(bad)
    assert [service.batch_size(k) for k in (1, 2, 3, 5, 8, 9)] == [1, 2, 4, 8, 8, 16]


def test_the_engine_batches_by_method_and_bucket_in_powers_of_two():
    """Without a server: the jobs waiting when the engine looks are grouped as the docs say."""
    ran = []

    class Recording(service.Engine):
        def _run(self, jobs):
            ran.append([(job.method.name, job.instance.half_sizes.shape[0]) for job in jobs])
            for job in jobs:
                job.future.set_result(None)

    engine = Recording(None, service.Limits(max_batch=8))
    small, large, other = _one(5, 40, seed=1), _one(6, 37, seed=2), _one(3, 20, seed=3)
    greedy, budget, drawn = (service.parse_method(m, 30.0) for m in ("greedy", "greedy+refine@0.01", "sample:2"))
    jobs = ([service._Job("solve", budget, 0, instance=small) for _ in range(7)]
            + [service._Job("solve", greedy, 0, instance=i) for i in (small, other, large)]
            + [service._Job("solve", drawn, 0, instance=small) for _ in range(2)])
    for job in jobs:
        engine.submit(job)
    engine._thread.start()
    engine.stop()
    assert [len(b) for b in ran] == [4, 2, 1, 2, 1, 1, 1]  # 7 budgeted as 4 + 2 + 1, one at a time when drawn
    assert ran[3] == [("greedy", 40), ("greedy", 37)]  # one bucket (8x40); the (3, 20) map is another
    assert all(job.future.done() for job in jobs)
