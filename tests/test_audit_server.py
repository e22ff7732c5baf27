"""Audit server: nothing outside previews/ is served (plain, encoded, double-encoded traversal),
bad verdicts get a 4xx and change nothing, concurrent verdicts are all kept, restarts keep them."""

from __future__ import annotations

import http.client
import json
import os
import threading

import pytest

from terrainforge.audit.sampling import SampleParams, draw_sample, save_sample
from terrainforge.audit.server import AuditServer
from test_audit_sampling import corpus

PNG = b"\x89PNG\r\n\x1a\n" + b"0" * 32


@pytest.fixture
def audit(tmp_path):
    """An audit folder of 12 clips with stand-in preview files, a secret beside it, and its server."""
    folder = tmp_path / "audit"
    sample = draw_sample(corpus({"stairs": 3, "chair": 3, "box": 3, "other": 3}), SampleParams(size=12),
                         "data.parquet", "b" * 64)
    save_sample(folder, sample)
    for clip in sample.clips:
        out = folder / "previews" / f"{clip.index:04d}"
        out.mkdir(parents=True)
        (out / "key0.png").write_bytes(PNG)
        (out / "preview.json").write_text(json.dumps({"clip_id": clip.clip_id, "animation": "clip.gif",
                                                      "keyframes": [{"file": "key0.png", "label": "t"}]}))
    (tmp_path / "secret.txt").write_text("secret")
    (folder / "previews" / "0000" / "escape.png").symlink_to(tmp_path / "secret.txt")
    server = AuditServer(folder, port=0).start()
    yield server, sample, folder
    server.stop()


def request(server, method, path, body=None, headers=None):
    host, port = server.httpd.server_address[:2]
    conn = http.client.HTTPConnection(host, port, timeout=10)
    headers = dict(headers or {})
    # the path goes out exactly as written
    conn.putrequest(method, path, skip_host="Host" in headers, skip_accept_encoding=True)
    if body is not None:
        headers.setdefault("Content-Length", str(len(body)))
    for key, value in headers.items():
        conn.putheader(key, value)
    conn.endheaders()
    if body is not None:
        conn.send(body)
    response = conn.getresponse()
    data = response.read()
    conn.close()
    return response.status, data


def post_verdict(server, index, payload, **headers):
    body = payload if isinstance(payload, bytes) else json.dumps(payload).encode()
    headers = {"Content-Type": "application/json", **headers}
    return request(server, "POST", f"/api/verdict/{index}", body, headers)


def test_listens_on_loopback_and_serves_page_state_and_previews(audit):
    server, sample, _ = audit
    assert server.httpd.server_address[0] == "127.0.0.1"
    status, page = request(server, "GET", "/")
    assert status == 200 and b"terrainforge audit" in page
    status, state = request(server, "GET", "/api/state")
    state = json.loads(state)
    assert status == 200 and state["total"] == 12 and state["judged"] == 0
    assert state["clips"][0]["preview"]["keyframes"][0]["url"] == "/files/0000/key0.png"
    assert request(server, "GET", "/files/0000/key0.png") == (200, PNG)
    assert request(server, "GET", "/files/0000%2Fkey0.png")[0] == 200  # an encoded slash is still inside


@pytest.mark.parametrize("path", [
    "/files/../sample.json", "/files/0000/../../sample.json", "/files/%2e%2e/sample.json",
    "/files/%2E%2E%2Fsample.json", "/files/0000/%2e%2e%2f%2e%2e%2f%2e%2e%2fsecret.txt",
    "/files/%252e%252e/sample.json", "/files/%252e%252e%252fsample.json", "/files/0000/%252e%252e%252f..%252fsecret.txt",
    "/files/..%5csample.json", "/files//etc/passwd", "/files/%2fetc%2fpasswd", "/files/0000/escape.png",
    "/files/0000/key0.png%00.json", "/files/0000/preview.json/..", "/static/../server.py", "/static/%2e%2e/server.py",
    "/../sample.json", "/%2e%2e/sample.json", "/files/0000/%ff.png", "/sample.json", "/verdicts/0000.json",
])
def test_nothing_outside_previews_is_served(audit, path):
    server, _, _ = audit
    status, body = request(server, "GET", path)
    assert status == 404, (path, status)
    assert b"secret" not in body and b"dataset_sha256" not in body


def test_requests_for_another_host_are_refused(audit):
    server, sample, folder = audit
    assert request(server, "GET", "/api/state", headers={"Host": "attacker.example:80"})[0] == 421
    clip = sample.clips[0]
    good = {"clip_id": clip.clip_id, "correct": True, "failure_mode": None}
    assert post_verdict(server, 0, good, Host="attacker.example")[0] == 421
    assert post_verdict(server, 0, good, Origin="http://attacker.example")[0] == 403
    assert not (folder / "verdicts").exists()


def test_bad_verdicts_get_a_4xx_and_change_nothing(audit):
    server, sample, folder = audit
    clip = sample.clips[1]
    good = {"clip_id": clip.clip_id, "correct": False, "failure_mode": "missing_support", "note": "n"}
    assert post_verdict(server, 1, good)[0] == 200
    before = (folder / "verdicts" / "0001.json").read_bytes()
    bad = [
        (1, b"{not json", 400), (1, b"[1, 2]", 400), (1, b"\xff\xfe", 400), (1, b"null", 400),
        (1, dict(good, clip_id=sample.clips[2].clip_id), 400), (1, dict(good, correct="yes"), 400),
        (1, dict(good, correct=1), 400), (1, dict(good, failure_mode=None), 400),
        (1, dict(good, failure_mode="bad_mode"), 400), (1, dict(good, correct=True), 400),
        (1, dict(good, extra=1), 400), (1, dict(good, note="x" * 2001), 400), (1, dict(good, note=5), 400),
        (12, good, 404), (-1, good, 404), ("1x", good, 404), ("99999999999999999999", good, 404),
    ]
    for index, payload, expected in bad:
        status, body = post_verdict(server, index, payload)
        assert status == expected, (index, payload, status, body)
        assert "error" in json.loads(body)
    assert post_verdict(server, 1, good, **{"Content-Type": "text/plain"})[0] == 415
    assert post_verdict(server, 1, b"x" * 20000)[0] == 413
    assert request(server, "POST", "/api/verdict/1", None, {"Content-Type": "application/json"})[0] == 411
    assert request(server, "PUT", "/api/verdict/1", b"{}", {"Content-Type": "application/json"})[0] == 405
    assert request(server, "DELETE", "/api/verdict/1")[0] == 405
    assert (folder / "verdicts" / "0001.json").read_bytes() == before
    assert sorted(os.listdir(folder / "verdicts")) == ["0001.json"]  # no temporary file left either
    assert json.loads(request(server, "GET", "/api/state")[1])["judged"] == 1


def test_concurrent_verdicts_are_all_kept_and_survive_a_restart(audit):
    server, sample, folder = audit
    barrier = threading.Barrier(24)
    results = []

    def judge(k):
        clip = sample.clips[k % 12]
        payload = {"clip_id": clip.clip_id, "correct": k % 3 != 0,
                   "failure_mode": None if k % 3 else "penetration", "note": f"judge {k}"}
        barrier.wait()
        results.append(post_verdict(server, clip.index, payload)[0])

    threads = [threading.Thread(target=judge, args=(k,)) for k in range(24)]  # every clip twice at once
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert results == [200] * 24
    state = json.loads(request(server, "GET", "/api/state")[1])
    assert state["judged"] == 12
    for index, verdict in state["verdicts"].items():
        assert verdict["note"] in (f"judge {int(index)}", f"judge {int(index) + 12}")
    assert sorted(os.listdir(folder / "verdicts")) == [f"{i:04d}.json" for i in range(12)]
    server.stop()
    again = AuditServer(folder, port=0).start()
    try:
        assert json.loads(request(again, "GET", "/api/state")[1])["verdicts"] == state["verdicts"]
    finally:
        again.stop()
