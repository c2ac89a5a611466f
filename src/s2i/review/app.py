"""``s2i review RUN_DIR``: a local page that asks a person about a run's queued segments.

A Flask app served on 127.0.0.1 only, on a free port: one segment at a time, with its path in 3-D
beside the expert paths of the same phase, its speed and gripper opening over time, the camera
frames at its start and end (image datasets), its vote and where it lies in its demo. Keys ``h``
(high), ``l`` (low), ``s`` (skip), ``u`` (undo), or the buttons. Every answer is written to
``RUN_DIR/labels.json`` at once (:class:`~s2i.review.review.Review`).
"""

from __future__ import annotations

import socket
from pathlib import Path

from s2i.errors import DataError, MissingDependencyError
from s2i.review import figures
from s2i.review.review import Review

HOST = "127.0.0.1"  # never reachable from another machine


def _flask():
    try:
        import flask
    except ImportError as exc:
        raise MissingDependencyError(f"s2i review needs Flask ({exc}): pip install 's2i[review]'") from exc
    return flask


def create_app(review: Review):
    """The review page and its small JSON API over ``review``."""
    flask = _flask()
    app = flask.Flask("s2i.review")

    def png(data: bytes):
        return flask.Response(data, mimetype="image/png", headers={"Cache-Control": "no-store"})

    def state() -> dict:
        queue = review.queue()
        return {
            "current": review.context(queue[0]) if queue else None,
            "left": len(queue),
            "answered": len(review.labels),
            "can_undo": bool(review.history),
            "refit": review.refit_command(),
            "images": bool(review.image_keys()),
        }

    @app.errorhandler(DataError)
    def refused(exc):
        return flask.jsonify({"error": str(exc)}), 400

    @app.get("/")
    def page():
        return flask.Response(PAGE, mimetype="text/html")

    @app.get("/api/state")
    def get_state():
        return flask.jsonify(state())

    @app.post("/api/answer")
    def post_answer():
        body = flask.request.get_json(force=True)
        review.answer(int(body["id"]), str(body["quality"]))
        return flask.jsonify(state())

    @app.post("/api/skip")
    def post_skip():
        review.skip(int(flask.request.get_json(force=True)["id"]))
        return flask.jsonify(state())

    @app.post("/api/undo")
    def post_undo():
        review.undo()
        return flask.jsonify(state())

    @app.get("/segment/<int:query>/path.png")
    def path_png(query: int):
        c = review.context(query)
        ep = review.episode("mixed", c["demo"])
        experts = [review.episode("expert", n) for n in review.expert_names()]
        refs = figures.same_phase(experts, c["segment"], review.segmentation_config())
        return png(figures.path_png(ep.eef_pos[c["start"] : c["end"]], refs))

    @app.get("/segment/<int:query>/profile.png")
    def profile_png(query: int):
        c = review.context(query)
        return png(figures.profile_png(review.episode("mixed", c["demo"]), c["start"], c["end"]))

    @app.get("/segment/<int:query>/frame/<which>.png")
    def frame_png(query: int, which: str):
        keys = review.image_keys()
        if which not in ("start", "end") or not keys:
            flask.abort(404)
        c = review.context(query)
        frames = review.episode("mixed", c["demo"]).images[keys[0]]
        return png(figures.frame_png(frames[c["start"] if which == "start" else c["end"] - 1]))

    return app


def free_port() -> int:
    with socket.socket() as s:
        s.bind((HOST, 0))
        return int(s.getsockname()[1])


def make_server(run_dir: Path | str, port: int = 0):
    """A threaded server of the review of ``run_dir`` on 127.0.0.1 (``port`` 0: a free one);
    ``server.server_port`` is the port, ``serve_forever()`` serves."""
    from werkzeug.serving import make_server as _make

    return _make(HOST, port or free_port(), create_app(Review(run_dir)), threaded=True)


def serve(run_dir: Path | str, port: int = 0, open_browser: bool = True, echo=print) -> None:
    """Serve the review of ``run_dir`` until interrupted; open a browser where one exists."""
    server = make_server(run_dir, port)
    url = f"http://{HOST}:{server.server_port}/"
    echo(f"reviewing {run_dir} at {url} (Ctrl-C to stop; every answer is saved at once)")
    if open_browser:
        import webbrowser

        try:
            webbrowser.get().open(url)
        except webbrowser.Error:
            echo("no browser found here: open the address above in one")
    try:
        server.serve_forever()
    finally:
        server.server_close()


PAGE = """<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>s2i review</title>
<style>
 body { font-family: system-ui, sans-serif; margin: 1.5em; color: #222; }
 #figs img { border: 1px solid #ddd; margin: 0 .5em .5em 0; vertical-align: top; }
 .bar { position: relative; height: 14px; background: #eee; width: 600px; margin: .3em 0 1em; }
 .bar span { position: absolute; top: 0; bottom: 0; background: #3b7dd8; }
 button { font-size: 1.05em; margin-right: .4em; padding: .35em .9em; }
 #msg { color: #b00; }
 code { background: #f4f4f4; padding: .2em .4em; }
</style></head>
<body>
<h1>Is this segment good to imitate?</h1>
<div id="status"></div>
<div id="segment" hidden>
  <p id="where"></p><div class="bar"><span id="span"></span></div>
  <p id="vote"></p>
  <div id="figs"></div>
  <p>
    <button id="high" title="h">High (h)</button><button id="low" title="l">Low (l)</button>
    <button id="skip" title="s">Skip (s)</button><button id="undo" title="u">Undo (u)</button>
  </p>
</div>
<div id="done" hidden>
  <p>No segment left to ask. Refit with your labels and get the next questions:</p>
  <p><code id="refit"></code></p>
  <p><button id="undo2">Undo (u)</button></p>
</div>
<p id="msg"></p>
<script>
let state = null;
function esc(s) { const d = document.createElement("div"); d.textContent = String(s); return d.innerHTML; }
async function call(method, url, body) {
  const r = await fetch(url, {method, headers: {"Content-Type": "application/json"},
                              body: body === undefined ? undefined : JSON.stringify(body)});
  const j = await r.json();
  if (!r.ok) { document.getElementById("msg").textContent = j.error || r.statusText; return; }
  document.getElementById("msg").textContent = "";
  state = j; show();
}
function show() {
  const c = state.current;
  document.getElementById("status").textContent =
    `${state.answered} labeled so far, ${state.left} to go in this queue.`;
  document.getElementById("segment").hidden = !c;
  document.getElementById("done").hidden = !!c;
  document.getElementById("refit").textContent = state.refit;
  document.body.dataset.query = c ? c.id : "";
  if (!c) return;
  document.getElementById("where").innerHTML =
    `<b>${esc(c.demo)}</b>, steps ${c.start}&ndash;${c.end - 1}` +
    (c.segment === null ? "" : ` (segment ${c.segment + 1} of ${c.segments})`) + ` of ${c.demo_length}`;
  const span = document.getElementById("span");
  span.style.left = (100 * c.start / c.demo_length) + "%";
  span.style.width = (100 * (c.end - c.start) / c.demo_length) + "%";
  document.getElementById("vote").textContent =
    `The vote says ${c.score >= 0.5 ? "high" : "low"} (score ${c.score.toFixed(2)}). Asked because: ${c.reason}.`;
  let figs = `<img alt="path in 3-D" src="/segment/${c.id}/path.png">` +
             `<img alt="speed and gripper" src="/segment/${c.id}/profile.png">`;
  if (state.images) figs += `<img alt="start frame" src="/segment/${c.id}/frame/start.png">` +
                            `<img alt="end frame" src="/segment/${c.id}/frame/end.png">`;
  document.getElementById("figs").innerHTML = figs;
}
function act(what) {
  if (what === "undo") return call("POST", "/api/undo", {});
  if (!state || !state.current) return;
  const id = state.current.id;
  if (what === "skip") return call("POST", "/api/skip", {id});
  return call("POST", "/api/answer", {id, quality: what});
}
for (const [id, what] of [["high", "high"], ["low", "low"], ["skip", "skip"], ["undo", "undo"], ["undo2", "undo"]])
  document.getElementById(id).addEventListener("click", () => act(what));
document.addEventListener("keydown", (e) => {
  const what = {h: "high", l: "low", s: "skip", u: "undo"}[e.key];
  if (what && !e.ctrlKey && !e.metaKey && !e.altKey) { e.preventDefault(); act(what); }
});
call("GET", "/api/state");
</script>
</body></html>
"""

__all__ = ["HOST", "create_app", "free_port", "make_server", "serve"]
