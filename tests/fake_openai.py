"""A scripted OpenAI-compatible server on 127.0.0.1 for the tests (see ``FakeOpenAI``).

It speaks just enough of ``POST /v1/chat/completions`` (and ``GET /v1/models``) and plays a script of
replies: good JSON, malformed JSON, slow answers, HTTP errors; or a behaviour per requested model name. It
records every request so the tests can check what was sent.
"""

import contextlib
import json
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer


def completion(content: str) -> dict:
    msg = {"role": "assistant", "content": content}
    return {"id": "c1", "object": "chat.completion", "choices": [{"index": 0, "message": msg, "finish_reason": "stop"}]}


def good(obj):
    return lambda req: (200, completion(json.dumps(obj)), 0.0)


def text(content):
    return lambda req: (200, completion(content), 0.0)


def error(status, message):
    return lambda req: (status, {"error": {"message": message, "type": "invalid_request_error"}}, 0.0)


def slow(delay_s, obj):
    return lambda req: (200, completion(json.dumps(obj)), delay_s)


class FakeOpenAI(ThreadingHTTPServer):
    daemon_threads = True

    def __init__(self):
        super().__init__(("127.0.0.1", 0), _Handler)
        self.script = []  # behaviours, one per request; the last repeats
        self.by_model = {}  # or: a behaviour per requested model name (the model picks its own answers)
        self.requests = []  # {"path", "headers", "body"} per request
        self.stop = threading.Event()
        self.base_url = f"http://127.0.0.1:{self.server_address[1]}/v1"

    def behaviour(self, body):
        if body.get("model") in self.by_model:
            return self.by_model[body["model"]]
        return self.script.pop(0) if len(self.script) > 1 else self.script[0]

    def handle_error(self, request, client_address):  # a client that timed out hung up: not an error here
        pass


class _Handler(BaseHTTPRequestHandler):
    server: FakeOpenAI

    def do_GET(self):  # `GET /v1/models`: the client's reachability check
        data = json.dumps({"object": "list", "data": [{"id": "scripted", "object": "model"}]}).encode()
        self.send_response(200 if self.path == "/v1/models" else 404)
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(data)))
        self.end_headers()
        self.wfile.write(data)

    def do_POST(self):
        body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
        srv = self.server
        srv.requests.append({"path": self.path, "headers": dict(self.headers), "body": body})
        if self.path != "/v1/chat/completions":
            status, payload, delay = 404, {"error": {"message": "not found"}}, 0.0
        else:
            status, payload, delay = srv.behaviour(body)(body)
        if delay and srv.stop.wait(delay):
            return
        data = json.dumps(payload).encode()
        self.send_response(status)
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(data)))
        self.end_headers()
        self.wfile.write(data)

    def log_message(self, *args):
        pass


@contextlib.contextmanager
def serve():
    srv = FakeOpenAI()
    thread = threading.Thread(target=srv.serve_forever, kwargs={"poll_interval": 0.02}, daemon=True)
    thread.start()
    try:
        yield srv
    finally:
        srv.stop.set()
        srv.shutdown()
        srv.server_close()
