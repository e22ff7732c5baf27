// The audit page: one clip at a time; each verdict is POSTed at once and the page moves on only
// when the server has stored it. Nothing the page shows is inserted as HTML (clip names are data).
"use strict";
let state = null;
let current = 0;
const $ = (id) => document.getElementById(id);

function el(tag, text, attrs) {
  const node = document.createElement(tag);
  if (text !== undefined && text !== null) node.textContent = text;
  for (const [k, v] of Object.entries(attrs || {})) node.setAttribute(k, v);
  return node;
}

function status(text, kind) {
  const s = $("status");
  s.textContent = text;
  s.className = kind || "";
}

function fmt(value, digits, unit) {
  if (value === null || value === undefined) return "n/a";
  return Number(value).toFixed(digits) + (unit || "");
}

function firstUnjudged(from) {
  for (let k = 0; k < state.total; k++) {
    const i = (from + k) % state.total;
    if (!(String(i) in state.verdicts)) return i;
  }
  return Math.min(from, state.total - 1);
}

function showProgress() {
  const judged = Object.keys(state.verdicts).length;
  $("progress-text").textContent = `judged ${judged} / ${state.total}`;
  $("progress-fill").style.width = `${(100 * judged) / Math.max(1, state.total)}%`;
}

function showClip() {
  const clip = state.clips[current];
  const verdict = state.verdicts[String(current)];
  $("position").textContent = `clip ${current + 1} of ${state.total}`;
  $("clip-title").textContent = clip.source;
  $("clip-title").title = clip.clip_id;
  $("category").textContent = clip.category_label;
  const q = clip.quality;
  const rows = [
    ["duration", fmt(clip.num_frames / clip.fps, 1, " s")],
    ["boxes", String(clip.num_primitives)],
    ["contacts on support", q.contacts_on_support === null ? "n/a" : fmt(100 * q.contacts_on_support, 0, " %")],
    ["deepest penetration", q.penetration_max_m === null ? "n/a" : fmt(100 * q.penetration_max_m, 1, " cm")],
    ["frames penetrating > 1 cm", q.penetration_rate === null ? "n/a" : fmt(100 * q.penetration_rate, 1, " %")],
    ["time on raised supports", fmt(q.contact_seconds, 1, " s")],
    ["floor height", fmt(q.floor_z_m, 3, " m")],
  ];
  const table = $("figures");
  table.replaceChildren(...rows.map(([k, v]) => {
    const tr = el("tr");
    tr.append(el("td", k), el("td", v));
    return tr;
  }));
  const previews = $("previews");
  const preview = clip.preview;
  if (!preview || preview.error) {
    previews.replaceChildren(el("div", preview ? `preview failed: ${preview.error}` : "no preview rendered for this clip",
                                { class: "missing" }));
  } else {
    const figure = (src, label, id) => {
      const fig = el("figure");
      fig.append(el("img", null, { src: src, alt: label, ...(id ? { id: id } : {}) }), el("figcaption", label));
      return fig;
    };
    previews.replaceChildren(figure(preview.animation, "whole clip (animation)", "animation"),
                             ...preview.keyframes.map((k) => figure(k.url, k.label)));
  }
  document.querySelectorAll("#modes input").forEach((input) => {
    input.checked = !!verdict && verdict.failure_mode === input.value;
  });
  $("note").value = verdict ? verdict.note : "";
  $("btn-correct").classList.toggle("chosen", !!verdict && verdict.correct);
  $("btn-incorrect").classList.toggle("chosen", !!verdict && !verdict.correct);
  $("current-verdict").textContent = verdict
    ? `judged: ${verdict.correct ? "correct" : "incorrect (" + modeLabel(verdict.failure_mode) + ")"}`
    : "not judged yet";
  showProgress();
}

function modeLabel(key) {
  const found = state.failure_modes.find(([k]) => k === key);
  return found ? found[1] : key;
}

function selectedMode() {
  const input = document.querySelector("#modes input:checked");
  return input ? input.value : null;
}

async function judge(correct) {
  const mode = correct ? null : selectedMode();
  if (!correct && !mode) {
    status("choose a failure mode first (keys 1-7), then Incorrect", "error");
    return;
  }
  const clip = state.clips[current];
  const body = { clip_id: clip.clip_id, correct: correct, failure_mode: mode, note: $("note").value };
  let answer;
  try {
    const response = await fetch(`/api/verdict/${current}`, {
      method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(body),
    });
    answer = await response.json();
    if (!response.ok) throw new Error(answer.error || response.statusText);
  } catch (error) {
    status(`NOT saved: ${error.message} (is the server running?)`, "error");
    return;
  }
  state.verdicts[String(current)] = answer.saved;
  const saved = `saved clip ${current + 1}: ${correct ? "correct" : "incorrect, " + modeLabel(mode)}`;
  if (answer.judged >= answer.total) {
    status(`${saved}; all ${answer.total} judged: \`terrainforge audit report\` prints the table`, "ok");
    move(1);
    return;
  }
  status(saved, "ok");
  // on to the next clip not judged yet (skipped ones come round again at the end)
  const next = firstUnjudged((current + 1) % state.total);
  current = next;
  move(0);
}

function move(step) {
  // a button keeping the focus would take the next Space or Enter as another verdict
  if (document.activeElement && document.activeElement.tagName === "BUTTON") document.activeElement.blur();
  current = Math.max(0, Math.min(state.total - 1, current + step));
  showClip();
  window.scrollTo(0, 0);
}

function buildModes() {
  const box = $("modes");
  state.failure_modes.forEach(([key, label], i) => {
    const input = el("input", null, { type: "radio", name: "mode", value: key, id: `mode-${key}` });
    const tag = el("label", null, { for: `mode-${key}` });
    tag.append(input, ` ${label} `, el("kbd", String(i + 1)));
    box.append(tag);
  });
}

document.addEventListener("keydown", (event) => {
  if (!state || event.ctrlKey || event.metaKey || event.altKey) return;
  if (event.target === $("note")) {
    if (event.key === "Escape") $("note").blur();
    return;
  }
  const key = event.key.toLowerCase();
  const digit = Number(event.key);
  if (key === "c") judge(true);
  else if (key === "x") judge(false);
  else if (key === "b" || event.key === "ArrowLeft") move(-1);
  else if (key === "s" || event.key === "ArrowRight") move(1);
  else if (key === "n") { $("note").focus(); event.preventDefault(); }
  else if (digit >= 1 && digit <= state.failure_modes.length) {
    $(`mode-${state.failure_modes[digit - 1][0]}`).checked = true;
    status(`failure mode: ${state.failure_modes[digit - 1][1]}; press X to save Incorrect`);
  } else return;
  event.preventDefault();
});

async function main() {
  const response = await fetch("/api/state");
  state = await response.json();
  $("dataset").textContent = `${state.dataset} (sha256 ${state.dataset_sha256.slice(0, 12)})`;
  $("note").maxLength = state.max_note;
  buildModes();
  $("btn-correct").onclick = () => judge(true);
  $("btn-incorrect").onclick = () => judge(false);
  $("btn-back").onclick = () => move(-1);
  $("btn-skip").onclick = () => move(1);
  current = firstUnjudged(0);
  showClip();
}

main().catch((error) => status(`could not load the audit: ${error.message}`, "error"));
