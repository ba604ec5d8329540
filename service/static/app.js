// The retarget page: uploads the chosen image to POST /retarget and POST /importance
// (multipart, fetch) and shows input, importance map and output side by side.
"use strict";

const $ = (id) => document.getElementById(id);
const urls = {};

function show(id, blob) {
  if (urls[id]) URL.revokeObjectURL(urls[id]);
  urls[id] = URL.createObjectURL(blob);
  $(id).src = urls[id];
  return urls[id];
}

function setStatus(text, isError = false) {
  $("status").textContent = text;
  $("status").className = isError ? "error" : "";
}

async function problemText(response) {
  try {
    const problem = await response.json();
    return `${response.status} ${problem.title}: ${problem.detail}`;
  } catch (e) {
    return `${response.status} ${response.statusText}`;
  }
}

function formFor(file, fields) {
  const body = new FormData();
  body.append("image", file, file.name);
  for (const [name, value] of Object.entries(fields)) {
    if (value !== "" && value !== null && value !== undefined) body.append(name, value);
  }
  return body;
}

function aspectValue() {
  const choice = $("aspect").value;
  return choice === "custom" ? $("custom").value.trim() : choice;
}

$("aspect").addEventListener("change", () => {
  $("custom-label").hidden = $("aspect").value !== "custom";
});

$("file").addEventListener("change", () => {
  const file = $("file").files[0];
  if (!file) return;
  show("input", file);
  $("input").onload = () => {
    $("input-size").textContent = `${$("input").naturalWidth} × ${$("input").naturalHeight}`;
  };
});

$("form").addEventListener("submit", async (event) => {
  event.preventDefault();
  const file = $("file").files[0];
  if (!file) {
    setStatus("choose an image first", true);
    return;
  }
  $("go").disabled = true;
  setStatus("working…");
  const importance = $("importance").value;
  try {
    const [output, map] = await Promise.all([
      fetch("/retarget", {
        method: "POST",
        headers: { Accept: "image/*" },
        body: formFor(file, {
          aspect: aspectValue(), mesh: $("mesh").value, importance,
          crop: $("crop").value, lines: $("lines").value,
          line_min_length: $("line-min-length").value, line_weight: $("line-weight").value,
          upright: $("upright").value,
          format: $("format").value,
        }),
      }),
      fetch("/importance", { method: "POST", body: formFor(file, { importance }) }),
    ]);
    if (map.ok) show("importance-map", await map.blob());
    if (!output.ok) {
      setStatus(await problemText(output), true);
      return;
    }
    const blob = await output.blob();
    const url = show("output", blob);
    const width = output.headers.get("X-Retarget-Width");
    const height = output.headers.get("X-Retarget-Height");
    $("output-size").textContent = `${width} × ${height}`;
    const ext = (blob.type.split("/")[1] || "png").replace("jpeg", "jpg");
    $("download").href = url;
    $("download").download = `retargeted-${width}x${height}.${ext}`;
    $("download").hidden = false;
    $("timings").textContent = output.headers.get("X-Retarget-Timings") || "";
    setStatus("done");
  } catch (error) {
    setStatus(`request failed: ${error}`, true);
  } finally {
    $("go").disabled = false;
  }
});
