// Interactive editing: handles, brushes and a live preview through POST /retarget/preview.
// The image is uploaded once; later requests name it by the digest the server answered
// with (a 409 image-not-held means: send it again). Requests carry a sequence number and
// an answer older than the one shown is dropped, so the latest request wins. At most
// MAX_IN_FLIGHT requests run at once; moves made meanwhile are coalesced into one.
"use strict";

(() => {
  const $ = (id) => document.getElementById(id);
  const PREVIEW_SIDE = 512;   // longer side of the preview render, pixels
  const MASK_SIDE = 256;      // longer side of the painted masks (the map's working size)
  const MAX_IN_FLIGHT = 2;    // one per worker of a two-core server
  const LINE_COLOUR = "#ffd600";  // the kept straight lines, drawn on the input
  const GRAB_RADIUS = 14;     // CSS pixels around a handle's target that pick it up

  const state = {
    file: null, input: null, width: 0, height: 0, digest: null,
    outWidth: 0, outHeight: 0, aspect: 1, handles: [], selected: -1,
    seq: 0, shownSeq: 0, inFlight: 0, pending: false, last: null, preview: null,
    protect: null, remove: null, autoMap: null, painted: { protect: false, remove: false },
    maskBlobs: null, dragging: -1, painting: false,
    stats: { sent: 0, shown: 0, dropped: 0, hit: 0, prepared: 0, notHeld: 0, errors: 0,
             latencies: [] },
  };
  window.__editor = state;  // read by the page tests

  const setStatus = (text, isError = false) => {
    $("edit-status").textContent = text;
    $("edit-status").className = isError ? "error" : "";
  };

  function outputSize(aspect) {
    // As the library's target_size: keep one side, shorten the other.
    if (aspect <= state.width / state.height) {
      return [Math.max(2, Math.round(state.height * aspect)), state.height];
    }
    return [state.width, Math.max(2, Math.round(state.width / aspect))];
  }

  function maskCanvas() {
    const scale = MASK_SIDE / Math.max(state.width, state.height);
    const canvas = document.createElement("canvas");
    canvas.width = Math.max(2, Math.round(state.width * scale));
    canvas.height = Math.max(2, Math.round(state.height * scale));
    const context = canvas.getContext("2d");
    context.fillStyle = "#000";
    context.fillRect(0, 0, canvas.width, canvas.height);
    return canvas;
  }

  // ------------------------------------------------------------------ starting

  async function start() {
    const file = $("file").files[0];
    if (!file) { setStatus("choose an image first", true); return; }
    state.file = file;
    state.input = await createImageBitmap(file);
    state.width = state.input.width;
    state.height = state.input.height;
    state.digest = null;
    state.handles = [];
    state.selected = -1;
    state.protect = maskCanvas();
    state.remove = maskCanvas();
    state.painted = { protect: false, remove: false };
    state.maskBlobs = null;
    state.autoMap = null;
    const slider = $("edit-aspect");
    slider.value = String(Math.min(Number(slider.max), state.width / state.height * 0.75));
    setAspect(Number(slider.value));
    const input = $("edit-input");
    const scale = Math.min(1, PREVIEW_SIDE / Math.max(state.width, state.height));
    input.width = Math.round(state.width * scale);
    input.height = Math.round(state.height * scale);
    drawInput();
    refreshHandleList();
    $("edit-download").disabled = false;
    schedule();
  }

  function setAspect(aspect) {
    const [oldWidth, oldHeight] = [state.outWidth, state.outHeight];
    state.aspect = aspect;
    [state.outWidth, state.outHeight] = outputSize(aspect);
    $("edit-aspect-value").textContent = aspect.toFixed(2);
    if (oldWidth) {  // targets follow the output's sides
      for (const handle of state.handles) {
        handle.dst = [(handle.dst[0] + 0.5) * state.outWidth / oldWidth - 0.5,
                      (handle.dst[1] + 0.5) * state.outHeight / oldHeight - 0.5];
      }
    }
  }

  // ------------------------------------------------------------------ requests

  async function maskBlobs() {
    if (state.maskBlobs) return state.maskBlobs;
    const blob = (canvas) => new Promise((done) => canvas.toBlob(done, "image/png"));
    const blobs = {};
    if (state.painted.protect) blobs.protect = await blob(state.protect);
    if (state.painted.remove) {
      // The automatic map with the removed strokes at zero, used alone (replace mode).
      if (!state.autoMap) {
        const body = new FormData();
        body.append("image", state.file, state.file.name);
        const answer = await fetch("/importance", { method: "POST", body });
        state.autoMap = await createImageBitmap(await answer.blob());
      }
      const map = maskCanvas();
      const context = map.getContext("2d");
      context.drawImage(state.autoMap, 0, 0, map.width, map.height);
      context.globalCompositeOperation = "multiply";
      const keep = maskCanvas();
      const keepContext = keep.getContext("2d");
      keepContext.fillStyle = "#fff";
      keepContext.fillRect(0, 0, keep.width, keep.height);
      keepContext.globalCompositeOperation = "difference";
      keepContext.drawImage(state.remove, 0, 0);  // white where removed -> black
      context.drawImage(keep, 0, 0);
      blobs.importance = await blob(map);
    }
    state.maskBlobs = blobs;
    return blobs;
  }

  // The page's method choices, the same for every preview and the full-size render, so
  // that the download is the last exact preview at full size.
  // (An input left empty is not sent: the service's default.)
  function appendMethod(body) {
    const fields = {
      mesh: "mesh", importance: "importance", lines: "lines",
      line_min_length: "line-min-length", line_weight: "line-weight", upright: "upright",
    };
    for (const [name, id] of Object.entries(fields)) {
      const value = $(id).value;
      if (value !== "") body.append(name, value);
    }
  }

  function pointsJSON() {
    return JSON.stringify(state.handles.map((h) => [h.src, h.dst]));
  }

  async function previewForm(withImage) {
    const body = new FormData();
    if (withImage || !state.digest) body.append("image", state.file, state.file.name);
    if (state.digest) body.append("digest", state.digest);
    body.append("width", String(state.outWidth));
    body.append("height", String(state.outHeight));
    body.append("points", pointsJSON());
    body.append("preview", String(PREVIEW_SIDE));
    // While a handle is dragged, frames skip the fold-over rounds; the release sends
    // the last position again, solved exactly.
    body.append("draft", state.dragging >= 0 ? "true" : "false");
    appendMethod(body);
    const masks = await maskBlobs();
    if (masks.protect) body.append("protect_mask", masks.protect, "protect.png");
    if (masks.importance) {
      body.append("importance_map", masks.importance, "importance.png");
      body.append("importance_mode", "replace");
    }
    return body;
  }

  function schedule() {
    if (!state.file) return;
    if (state.inFlight >= MAX_IN_FLIGHT) { state.pending = true; return; }
    send();
  }

  async function send() {
    const seq = ++state.seq;
    state.inFlight += 1;
    state.stats.sent += 1;
    const began = performance.now();
    try {
      let answer = await fetch("/retarget/preview", { method: "POST", body: await previewForm(false) });
      if (answer.status === 409) {  // this server does not hold the image: send it
        state.stats.notHeld += 1;
        answer = await fetch("/retarget/preview", { method: "POST", body: await previewForm(true) });
      }
      if (!answer.ok) {
        const problem = await answer.json().catch(() => ({}));
        state.stats.errors += 1;
        if (seq > state.shownSeq) setStatus(`${answer.status} ${problem.detail || answer.statusText}`, true);
        return;
      }
      const reply = await answer.json();
      if (seq < state.shownSeq) { state.stats.dropped += 1; return; }  // a newer one is shown
      state.shownSeq = seq;
      state.stats[reply.cache] = (state.stats[reply.cache] || 0) + 1;
      if (reply.draft) state.stats.drafts = (state.stats.drafts || 0) + 1;
      state.stats.shown += 1;
      state.stats.latencies.push(performance.now() - began);
      state.digest = reply.digest;
      state.last = reply;
      state.preview = await createImageBitmap(
        await (await fetch(`data:${reply.media_type};base64,${reply.image_base64}`)).blob());
      if (seq < state.shownSeq) return;
      drawOutput();
      const kept = JSON.stringify(reply.lines || []);
      if (kept !== state.drawnLines) { state.drawnLines = kept; drawInput(); }
      $("edit-size").textContent = `${reply.width} × ${reply.height}`;
      $("edit-timings").textContent = Object.entries(reply.timings)
        .map(([name, ms]) => `${name}=${ms.toFixed(1)}ms`).join(" ") + ` cache=${reply.cache}`;
      setStatus(`${state.handles.length} handle(s)`);
    } catch (error) {
      state.stats.errors += 1;
      setStatus(`request failed: ${error}`, true);
    } finally {
      state.inFlight -= 1;
      if (state.pending) { state.pending = false; schedule(); }
    }
  }

  // ------------------------------------------------------------------ drawing

  function drawInput() {
    const canvas = $("edit-input");
    const context = canvas.getContext("2d");
    context.drawImage(state.input, 0, 0, canvas.width, canvas.height);
    context.globalAlpha = 0.4;
    for (const [mask, colour] of [[state.protect, "#00c853"], [state.remove, "#d50000"]]) {
      const tinted = document.createElement("canvas");
      tinted.width = mask.width; tinted.height = mask.height;
      const t = tinted.getContext("2d");
      t.drawImage(mask, 0, 0);
      t.globalCompositeOperation = "multiply";
      t.fillStyle = colour;
      t.fillRect(0, 0, mask.width, mask.height);
      context.globalCompositeOperation = "screen";
      context.drawImage(tinted, 0, 0, canvas.width, canvas.height);
      context.globalCompositeOperation = "source-over";
    }
    context.globalAlpha = 1;
    const scale = canvas.width / state.width;
    // The lines the last answer keeps straight (lines auto), in input pixels.
    context.strokeStyle = LINE_COLOUR;
    context.lineWidth = 2;
    for (const [x0, y0, x1, y1] of (state.last && state.last.lines) || []) {
      context.beginPath();
      context.moveTo((x0 + 0.5) * scale, (y0 + 0.5) * scale);
      context.lineTo((x1 + 0.5) * scale, (y1 + 0.5) * scale);
      context.stroke();
    }
    state.handles.forEach((h, k) => marker(context, (h.src[0] + 0.5) * scale,
                                           (h.src[1] + 0.5) * scale, k));
  }

  function drawOutput() {
    const canvas = $("edit-output");
    const reply = state.last;
    if (!reply || !state.preview) return;
    canvas.width = state.preview.width;
    canvas.height = state.preview.height;
    const context = canvas.getContext("2d");
    context.drawImage(state.preview, 0, 0);
    const split = canvas.width * Number($("compare").value) / 100;
    if (split > 0) {  // before: the plain resize of the input, left of the split
      context.save();
      context.beginPath();
      context.rect(0, 0, split, canvas.height);
      context.clip();
      context.drawImage(state.input, 0, 0, canvas.width, canvas.height);
      context.restore();
      context.fillStyle = "#fff";
      context.fillRect(split - 1, 0, 2, canvas.height);
    }
    const sx = canvas.width / reply.width, sy = canvas.height / reply.height;
    if ($("mesh-toggle").checked) {
      const points = reply.mesh.deformed;
      context.strokeStyle = "rgba(255, 255, 255, 0.6)";
      context.lineWidth = 1;
      context.beginPath();
      for (const face of reply.mesh.faces) {
        face.forEach((v, j) => {
          const x = (points[v][0] + 0.5) * sx, y = (points[v][1] + 0.5) * sy;
          if (j === 0) context.moveTo(x, y); else context.lineTo(x, y);
        });
        context.closePath();
      }
      context.stroke();
    }
    state.handles.forEach((h, k) => marker(context, (h.dst[0] + 0.5) * sx,
                                           (h.dst[1] + 0.5) * sy, k));
  }

  function marker(context, x, y, k) {
    context.beginPath();
    context.arc(x, y, 6, 0, 2 * Math.PI);
    context.fillStyle = k === state.selected ? "#ffeb3b" : "#1a73e8";
    context.fill();
    context.strokeStyle = "#fff";
    context.lineWidth = 2;
    context.stroke();
  }

  function refreshHandleList() {
    const list = $("handle-list");
    list.replaceChildren(...state.handles.map((h, k) => {
      const option = document.createElement("option");
      option.value = String(k);
      option.textContent = `${k + 1}: (${h.src.map(Math.round).join(", ")})`;
      return option;
    }));
    list.value = String(state.selected);
  }

  // ------------------------------------------------------------------ interaction

  function canvasPoint(canvas, event) {
    const box = canvas.getBoundingClientRect();
    return [(event.clientX - box.left) * canvas.width / box.width,
            (event.clientY - box.top) * canvas.height / box.height];
  }

  const tool = () => document.querySelector("input[name=tool]:checked").value;

  function addHandle(x, y) {
    // The target starts where the plain stretch puts the point; the solve pins it there.
    const dst = [(x + 0.5) * state.outWidth / state.width - 0.5,
                 (y + 0.5) * state.outHeight / state.height - 0.5];
    state.handles.push({ src: [x, y], dst });
    state.selected = state.handles.length - 1;
    refreshHandleList();
    drawInput();
    drawOutput();
    schedule();
  }

  function paint(event) {
    const canvas = $("edit-input");
    const [x, y] = canvasPoint(canvas, event);
    const mask = tool() === "protect" ? state.protect : state.remove;
    const scale = mask.width / canvas.width;
    const context = mask.getContext("2d");
    context.fillStyle = "#fff";
    context.beginPath();
    context.arc(x * scale, y * scale, Number($("brush-size").value) * scale / 2, 0, 2 * Math.PI);
    context.fill();
    state.painted[tool()] = true;
    state.maskBlobs = null;
    drawInput();
  }

  $("edit-start").addEventListener("click", start);
  // A method changed while editing: preview again with it (a new preparation).
  for (const id of ["mesh", "importance", "lines", "line-min-length", "line-weight", "upright"]) {
    $(id).addEventListener("change", schedule);
  }
  const input = $("edit-input");
  input.addEventListener("pointerdown", (event) => {
    if (!state.file) return;
    if (tool() === "handle") {
      const [x, y] = canvasPoint(input, event);
      const scale = input.width / state.width;
      addHandle(x / scale - 0.5, y / scale - 0.5);
    } else {
      state.painting = true;
      input.setPointerCapture(event.pointerId);
      paint(event);
    }
  });
  input.addEventListener("pointermove", (event) => { if (state.painting) paint(event); });
  input.addEventListener("pointerup", () => {
    if (state.painting) { state.painting = false; schedule(); }  // one new preparation per stroke
  });
  input.addEventListener("keydown", (event) => {
    if (state.file && (event.key === "Enter" || event.key === " ")) {
      event.preventDefault();
      addHandle(state.width / 2 - 0.5, state.height / 2 - 0.5);  // the centre
    }
  });

  const output = $("edit-output");
  output.addEventListener("pointerdown", (event) => {
    if (!state.last) return;
    const [x, y] = canvasPoint(output, event);
    const box = output.getBoundingClientRect();
    const sx = output.width / state.outWidth, sy = output.height / state.outHeight;
    const radius = GRAB_RADIUS * output.width / box.width;
    let best = -1, bestDistance = radius;
    state.handles.forEach((h, k) => {
      const d = Math.hypot((h.dst[0] + 0.5) * sx - x, (h.dst[1] + 0.5) * sy - y);
      if (d <= bestDistance) { best = k; bestDistance = d; }
    });
    if (best < 0) return;
    state.dragging = best;
    state.selected = best;
    refreshHandleList();
    output.setPointerCapture(event.pointerId);
  });
  output.addEventListener("pointermove", (event) => {
    if (state.dragging < 0) return;
    const [x, y] = canvasPoint(output, event);
    moveHandle(state.dragging, x * state.outWidth / output.width - 0.5,
               y * state.outHeight / output.height - 0.5);
  });
  output.addEventListener("pointerup", () => {
    if (state.dragging < 0) return;
    state.dragging = -1;
    schedule();  // the exact solve of where the handle was dropped
  });
  output.addEventListener("keydown", (event) => {
    const steps = { ArrowLeft: [-1, 0], ArrowRight: [1, 0], ArrowUp: [0, -1], ArrowDown: [0, 1] };
    const step = steps[event.key];
    if (!step || state.selected < 0) return;
    event.preventDefault();
    const amount = event.shiftKey ? 10 : 1;
    const h = state.handles[state.selected];
    moveHandle(state.selected, h.dst[0] + step[0] * amount, h.dst[1] + step[1] * amount);
  });

  function moveHandle(k, x, y) {
    state.handles[k].dst = [Math.min(Math.max(x, -0.5), state.outWidth - 0.5),
                            Math.min(Math.max(y, -0.5), state.outHeight - 0.5)];
    drawOutput();
    schedule();
  }

  $("handle-list").addEventListener("change", () => {
    state.selected = Number($("handle-list").value);
    drawInput();
    drawOutput();
  });
  $("handle-remove").addEventListener("click", () => {
    if (state.selected < 0) return;
    state.handles.splice(state.selected, 1);
    state.selected = state.handles.length - 1;
    refreshHandleList();
    drawInput();
    schedule();
  });
  $("edit-aspect").addEventListener("input", () => {
    if (!state.file) return;
    setAspect(Number($("edit-aspect").value));
    schedule();
  });
  $("compare").addEventListener("input", drawOutput);
  $("mesh-toggle").addEventListener("change", drawOutput);

  $("edit-download").addEventListener("click", async () => {
    if (!state.file) return;
    setStatus("rendering full size…");
    const body = new FormData();
    body.append("image", state.file, state.file.name);
    body.append("width", String(state.outWidth));
    body.append("height", String(state.outHeight));
    body.append("points", pointsJSON());
    appendMethod(body);
    body.append("crop", "none");
    body.append("format", "png");
    const masks = await maskBlobs();
    if (masks.protect) body.append("protect_mask", masks.protect, "protect.png");
    if (masks.importance) {
      body.append("importance_map", masks.importance, "importance.png");
      body.append("importance_mode", "replace");
    }
    const began = performance.now();
    const answer = await fetch("/retarget", { method: "POST", body, headers: { Accept: "image/*" } });
    if (!answer.ok) {
      const problem = await answer.json().catch(() => ({}));
      setStatus(`${answer.status} ${problem.detail || answer.statusText}`, true);
      return;
    }
    state.finalSeconds = (performance.now() - began) / 1000;
    const url = URL.createObjectURL(await answer.blob());
    const link = document.createElement("a");
    link.href = url;
    link.download = `retargeted-${state.outWidth}x${state.outHeight}.png`;
    state.download = link.download;
    document.body.append(link);
    link.click();
    link.remove();
    setStatus(`full size ${state.outWidth} × ${state.outHeight} in ${state.finalSeconds.toFixed(2)} s`);
  });
})();
