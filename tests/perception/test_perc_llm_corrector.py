"""LAP-VC through a vision LLM: the OpenAI-compatible request and answer, exercised against a local test
server (no model is reachable from this project's machines), and every way an answer can be wrong."""

import base64
import json
import math
import threading
from http.server import BaseHTTPRequestHandler, HTTPServer

import numpy as np
import pytest

from tbbf_planner.camera import project_points
from tbbf_planner.errors import ModelError
from tbbf_planner.perception.correct import make_corrector
from tbbf_planner.perception.llm_corrector import DEFAULT_PROMPT, LLMCorrector, llm_corrector_from_env
from tbbf_planner.perception.prompts import Prompt
from tbbf_planner.perception.segment import ClassicalBackend
from tbbf_planner.therbligs import Therblig


class _Server:
    """A local HTTP server that records each request and answers with ``reply(body) -> (status, dict|str)``."""

    def __init__(self, reply):
        self.requests, self.reply = [], reply
        outer = self

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self):  # noqa: N802 - http.server's name
                body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
                outer.requests.append((self.path, dict(self.headers), body))
                status, payload = outer.reply(body)
                data = (payload if isinstance(payload, str) else json.dumps(payload)).encode()
                self.send_response(status)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(data)))
                self.end_headers()
                self.wfile.write(data)

            def log_message(self, *a):
                pass

        self.httpd = HTTPServer(("127.0.0.1", 0), Handler)
        self.endpoint = f"http://127.0.0.1:{self.httpd.server_address[1]}/v1"
        threading.Thread(target=self.httpd.serve_forever, daemon=True).start()

    def close(self):
        self.httpd.shutdown()
        self.httpd.server_close()


def _completion(points):
    return {"id": "x", "object": "chat.completion",
            "choices": [{"index": 0, "message": {"role": "assistant", "content": json.dumps({"points": points})}}]}


@pytest.fixture(scope="module")
def demo_seg(demo_view):
    return ClassicalBackend().segment(demo_view[0])


@pytest.fixture
def prompts(demo_scene):
    """A Grasp 20 mm off the block (along x) and a Use over the pad."""
    b, p = demo_scene.object("block"), demo_scene.object("pad")
    return [Prompt(0, Therblig.GRASP, 10, (b.x + 0.02, b.y, b.spec.height - 0.01), (math.nan, math.nan), "block"),
            Prompt(1, Therblig.USE, 40, (p.x, p.y, p.spec.height + 0.05), (math.nan, math.nan), "pad")]


def _uv(seg, p_W):
    return project_points(seg.view.camera.K, np.linalg.inv(seg.view.X_WC), np.asarray(p_W, float))


def test_the_request_and_the_answer_follow_the_protocol(demo_seg, demo_scene, prompts, monkeypatch):
    """The request is a chat completion with the model, the prompt, the points' pixels and the marked image;
    the answered pixels move the points on the table at their own heights, onto the block's centre."""
    monkeypatch.setenv("TEST_LLM_KEY", "sk-test")
    b = demo_scene.object("block")
    target = _uv(demo_seg, (b.x, b.y, prompts[0].p_WE[2]))

    def reply(body):
        pts = json.loads(body["messages"][1]["content"][0]["text"])["points"]
        return 200, _completion([{"id": 0, "u": float(target[0]), "v": float(target[1])},
                                 {"id": 1, "u": pts[1]["u"], "v": pts[1]["v"]}])

    srv = _Server(reply)
    try:
        corr = LLMCorrector(srv.endpoint, "vision-model", api_key_env="TEST_LLM_KEY").correct(prompts, demo_seg)
    finally:
        srv.close()
    (path, headers, body), = srv.requests
    assert path == "/v1/chat/completions" and headers["Authorization"] == "Bearer sk-test"
    assert body["model"] == "vision-model" and body["temperature"] == 0
    assert body["messages"][0] == {"role": "system", "content": DEFAULT_PROMPT}
    text, image = body["messages"][1]["content"]
    sent = json.loads(text["text"])
    assert sent["image_size"] == [demo_seg.view.rgb.shape[1], demo_seg.view.rgb.shape[0]]
    assert [p["therblig"] for p in sent["points"]] == ["G", "U"]
    np.testing.assert_allclose([sent["points"][0]["u"], sent["points"][0]["v"]], _uv(demo_seg, prompts[0].p_WE), atol=0.01)
    import cv2

    png = base64.b64decode(image["image_url"]["url"].removeprefix("data:image/png;base64,"))
    img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    assert img.shape == demo_seg.view.rgb.shape
    assert corr.backend == "llm" and corr.status == "ok"
    g, u = corr.prompts
    assert math.hypot(g.p_WE[0] - b.x, g.p_WE[1] - b.y) < 1e-3 and g.p_WE[2] == prompts[0].p_WE[2]
    assert math.hypot(u.p_WE[0] - prompts[1].p_WE[0], u.p_WE[1] - prompts[1].p_WE[1]) < 1e-3
    rec = corr.points[0]
    assert rec["correction_mm"][0] == pytest.approx(-20.0, abs=1.0) and rec["score_after"] >= rec["score_before"]


@pytest.mark.parametrize("status, payload, field", [
    (500, {"error": "overloaded"}, "corrector.endpoint"),
    (200, "not json", "response"),
    (200, {"choices": []}, "choices[0].message.content"),
    (200, {"choices": [{"message": {"content": "I think the block is left."}}]}, "choices[0].message.content"),
    (200, _completion([{"id": 0, "u": 100.0, "v": 100.0}]), "content.points"),
    (200, _completion([{"id": 0, "u": 100.0, "v": 100.0}, {"id": 0, "u": 1.0, "v": 1.0}]), "content.points[1]"),
    (200, _completion([{"id": 0, "u": 1e5, "v": 100.0}, {"id": 1, "u": 1.0, "v": 1.0}]), "content.points[0]"),
    (200, _completion([{"id": 0, "u": 1.0, "v": 1.0}, {"id": 1, "u": 2.0, "v": 2.0}]), "content.points[0]"),
])
def test_a_wrong_answer_is_a_named_error(demo_seg, prompts, status, payload, field):
    """An HTTP error, a non-JSON answer, no message, prose, a missing / repeated id, a pixel off the image,
    a move of far more than ``max_move_mm`` (a corner of the image): a ModelError naming the field."""
    srv = _Server(lambda body: (status, payload))
    try:
        with pytest.raises(ModelError) as ei:
            LLMCorrector(srv.endpoint, "m").correct(prompts, demo_seg)
    finally:
        srv.close()
    assert ei.value.field == field, ei.value


def test_configuration_is_named_when_missing_or_unreachable(demo_seg, prompts, monkeypatch, tmp_path):
    for var in ("TBBF_LLM_ENDPOINT", "TBBF_LLM_MODEL", "TBBF_LLM_PROMPT_FILE"):
        monkeypatch.delenv(var, raising=False)
    with pytest.raises(ModelError) as ei:
        make_corrector("llm")
    assert "TBBF_LLM_ENDPOINT" in ei.value.expected and "TBBF_LLM_MODEL" in ei.value.expected
    with pytest.raises(ModelError) as ei:
        LLMCorrector("http://127.0.0.1:9/v1", "m", prompt_file=str(tmp_path / "none.txt"))
    assert ei.value.field == "corrector.prompt_file"
    prompt = tmp_path / "prompt.txt"
    prompt.write_text("my prompt")
    monkeypatch.setenv("TBBF_LLM_ENDPOINT", "http://127.0.0.1:9/v1")  # the discard port: nothing listens
    monkeypatch.setenv("TBBF_LLM_MODEL", "m")
    monkeypatch.setenv("TBBF_LLM_PROMPT_FILE", str(prompt))
    c = llm_corrector_from_env(timeout_s=2.0)
    assert (c.endpoint, c.model, c.prompt_file, c.timeout_s) == ("http://127.0.0.1:9/v1", "m", str(prompt), 2.0)
    assert c.request_body(prompts, demo_seg.view)["messages"][0]["content"] == "my prompt"
    with pytest.raises(ModelError) as ei:
        c.correct(prompts, demo_seg)
    assert ei.value.field == "corrector.endpoint" and "reached" in ei.value.message
