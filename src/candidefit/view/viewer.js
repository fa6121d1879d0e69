// candidefit view: a small canvas-2D renderer of the CANDIDE-3 mesh (no third-party code).
// The page embeds the model (mean shape v_bar, triangles, the columns of S and A as sparse
// [row, value, ...] lists) and per frame s, a, the 3x4 projection P to the shown image's pixels,
// the head rotation R, e_flip and the error; moving a slider recomputes v = v_bar + S s + A a.
(function () {
  "use strict";
  const D = JSON.parse(document.getElementById("candidefit-data").textContent);
  const M = D.model;
  const N = M.v_bar.length / 3;
  const TRI = M.triangles;
  const NT = TRI.length / 3;
  const RGB = D.mesh_color;
  const MESH = "rgb(" + RGB.join(",") + ")";
  const MESH_FILL = "rgba(" + RGB.join(",") + ",0.10)";
  const $ = (id) => document.getElementById(id);
  const photo = $("photo-view"), meshView = $("mesh-view");
  const state = { frame: 0, s: new Float64Array(M.shape.names.length), a: new Float64Array(M.animation.names.length),
                  yaw: 0, pitch: 0, playing: false, image: null, wholePhoto: false };
  const sliders = { s: [], a: [] };

  // v = v_bar + S s + A a (Eq. 1), S and A as sparse columns
  function deform(s, a) {
    const v = Float64Array.from(M.v_bar);
    addColumns(v, M.shape.columns, s);
    addColumns(v, M.animation.columns, a);
    return v;
  }
  function addColumns(v, columns, x) {
    for (let k = 0; k < columns.length; k++) {
      const w = x[k];
      if (!w) continue;
      const c = columns[k];
      for (let j = 0; j < c.length; j += 2) v[c[j]] += w * c[j + 1];
    }
  }

  // homogeneous projection x = P [v; 1] -> pixels (NaN behind the camera)
  function project(P, v) {
    const out = new Float64Array(2 * N);
    for (let i = 0; i < N; i++) {
      const x = v[3 * i], y = v[3 * i + 1], z = v[3 * i + 2];
      const w = P[8] * x + P[9] * y + P[10] * z + P[11];
      out[2 * i] = (P[0] * x + P[1] * y + P[2] * z + P[3]) / w;
      out[2 * i + 1] = (P[4] * x + P[5] * y + P[6] * z + P[7]) / w;
    }
    return out;
  }

  // --- the view over the photo: the face's region (or the whole photo), in image pixels ---------
  const size = D.image_size;
  const PHOTO_W = 560, PHOTO_H = 480;
  let photoScale = 1, photoOffset = [0, 0];
  function meshBounds() {  // of the projected mesh of every frame, or null
    let x0 = Infinity, y0 = Infinity, x1 = -Infinity, y1 = -Infinity;
    for (const f of D.frames) {
      if (!f.P) continue;
      const p = project(f.P, deform(f.s, f.a));
      for (let i = 0; i < N; i++) {
        if (!isFinite(p[2 * i]) || !isFinite(p[2 * i + 1])) continue;
        x0 = Math.min(x0, p[2 * i]); x1 = Math.max(x1, p[2 * i]);
        y0 = Math.min(y0, p[2 * i + 1]); y1 = Math.max(y1, p[2 * i + 1]);
      }
    }
    return isFinite(x0) ? [x0, y0, x1, y1] : null;
  }
  function around(b, factor) {  // a region of the canvas's aspect about the box b, factor times its size
    const cx = (b[0] + b[2]) / 2, cy = (b[1] + b[3]) / 2;
    const h = factor * Math.max(b[3] - b[1], (b[2] - b[0]) * PHOTO_H / PHOTO_W, 1), w = h * PHOTO_W / PHOTO_H;
    return [cx - w / 2, cy - h / 2, w, h];
  }
  function clipped(r) {  // r moved (and shrunk) into the image
    const w = Math.min(r[2], size[0]), h = Math.min(r[3], size[1]);
    return [Math.max(0, Math.min(r[0], size[0] - w)), Math.max(0, Math.min(r[1], size[1] - h)), w, h];
  }
  const bounds = meshBounds();
  function layoutPhoto() {
    let region;
    if (size) {
      const face = bounds ? clipped(around(bounds, 2.2)) : null;
      const whole = !face || state.wholePhoto || face[2] * face[3] > 0.6 * size[0] * size[1];
      region = whole ? [0, 0, size[0], size[1]] : face;
      $("photo-region").hidden = !face || face[2] * face[3] > 0.6 * size[0] * size[1];
      $("photo-region").textContent = whole ? "Face" : "Whole photo";
    } else {
      region = bounds ? around(bounds, 1.3) : [0, 0, PHOTO_W, PHOTO_H];
    }
    photoScale = Math.min(PHOTO_W / region[2], PHOTO_H / region[3]);
    photo.width = Math.round(region[2] * photoScale);
    photo.height = Math.round(region[3] * photoScale);
    photoOffset = [-region[0] * photoScale, -region[1] * photoScale];
    photo.dataset.scale = String(photoScale);
    photo.dataset.offsetX = String(photoOffset[0]);
    photo.dataset.offsetY = String(photoOffset[1]);
  }
  $("photo-region").addEventListener("click", () => { state.wholePhoto = !state.wholePhoto; layoutPhoto(); draw(); });

  // --- a track's video frames: decoded when first shown (and the next few ahead of it) ---------
  const FRAMES = D.frame_images || [], AHEAD = 8;
  const decoded = new Map();  // image index -> Image (loading or loaded)
  function frameImage(k, onload) {
    if (!decoded.has(k)) {
      const img = new Image();
      img.videoFrame = FRAMES[k].frame;
      img.onload = () => { img.ready = true; if (onload) onload(); };
      img.onerror = () => { $("notes").textContent += " video frame " + FRAMES[k].frame + " could not be decoded"; };
      img.src = FRAMES[k].src;
      decoded.set(k, img);
    }
    return decoded.get(k);
  }
  function imageOf(f) {  // the image under frame f (its own video frame; until decoded, the last shown)
    if (!FRAMES.length) return state.image;
    if (f.image === null) return null;
    for (let k = f.image + 1; k < Math.min(FRAMES.length, f.image + AHEAD); k++) frameImage(k);
    const img = frameImage(f.image, () => { if (D.frames[state.frame].image === f.image) draw(); });
    if (img.ready) state.image = img;
    return state.image;
  }

  function drawPhoto(v) {
    const ctx = photo.getContext("2d");
    ctx.clearRect(0, 0, photo.width, photo.height);
    const f = D.frames[state.frame];
    const image = imageOf(f);
    photo.dataset.imageFrame = image && image.videoFrame !== undefined ? String(image.videoFrame) : "";
    if (image) {
      ctx.drawImage(image, photoOffset[0], photoOffset[1], size[0] * photoScale, size[1] * photoScale);
    }
    if (!f.P) {
      ctx.fillStyle = "#f0b35a"; ctx.font = "14px sans-serif";
      ctx.fillText(f.e_flip === null ? "no face in this frame" : "no pose in this frame", 12, 22);
      return;
    }
    const p = project(f.P, v);
    const sx = (i) => photoOffset[0] + photoScale * p[2 * i], sy = (i) => photoOffset[1] + photoScale * p[2 * i + 1];
    ctx.lineJoin = "round";
    ctx.lineWidth = Math.max(1, Math.min(2, photo.width / 300));
    ctx.strokeStyle = MESH; ctx.fillStyle = MESH_FILL;
    for (let t = 0; t < NT; t++) {
      const i = TRI[3 * t], j = TRI[3 * t + 1], k = TRI[3 * t + 2];
      if (!isFinite(p[2 * i] + p[2 * j] + p[2 * k])) continue;
      ctx.beginPath();
      ctx.moveTo(sx(i), sy(i)); ctx.lineTo(sx(j), sy(j)); ctx.lineTo(sx(k), sy(k)); ctx.closePath();
      ctx.fill(); ctx.stroke();
    }
  }

  // --- the mesh alone: rotation R of the frame, then the mouse's yaw and pitch ------------------
  let centre = [0, 0, 0], extent = 1;
  (function () {
    let lo = [Infinity, Infinity, Infinity], hi = [-Infinity, -Infinity, -Infinity];
    for (let i = 0; i < N; i++) for (let c = 0; c < 3; c++) {
      lo[c] = Math.min(lo[c], M.v_bar[3 * i + c]); hi[c] = Math.max(hi[c], M.v_bar[3 * i + c]);
    }
    centre = [0, 1, 2].map((c) => (lo[c] + hi[c]) / 2);
    extent = Math.max(hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]);
  })();

  function viewRotation(R) {
    const cy = Math.cos(state.yaw), sy = Math.sin(state.yaw), cp = Math.cos(state.pitch), sp = Math.sin(state.pitch);
    const U = [cy, 0, sy, sp * sy, cp, -sp * cy, -cp * sy, sp, cp * cy];  // R_x(pitch) R_y(yaw)
    const out = new Array(9);
    for (let r = 0; r < 3; r++) for (let c = 0; c < 3; c++) {
      out[3 * r + c] = U[3 * r] * R[c] + U[3 * r + 1] * R[3 + c] + U[3 * r + 2] * R[6 + c];
    }
    return out;
  }

  function drawMesh(v) {
    const ctx = meshView.getContext("2d");
    const W = meshView.width, H = meshView.height;
    ctx.fillStyle = "#2a2d33"; ctx.fillRect(0, 0, W, H);
    const R = viewRotation(D.frames[state.frame].R);
    const k = 0.8 * Math.min(W, H) / extent;
    const q = new Float64Array(3 * N);
    for (let i = 0; i < N; i++) {
      const x = v[3 * i] - centre[0], y = v[3 * i + 1] - centre[1], z = v[3 * i + 2] - centre[2];
      for (let r = 0; r < 3; r++) q[3 * i + r] = R[3 * r] * x + R[3 * r + 1] * y + R[3 * r + 2] * z;
    }
    const order = [];
    for (let t = 0; t < NT; t++) {
      const i = TRI[3 * t], j = TRI[3 * t + 1], l = TRI[3 * t + 2];
      order.push([q[3 * i + 2] + q[3 * j + 2] + q[3 * l + 2], t]);
    }
    order.sort((m, n) => n[0] - m[0]);  // far (large z, camera axes) first
    ctx.lineWidth = 1; ctx.strokeStyle = MESH; ctx.lineJoin = "round";
    for (const [, t] of order) {
      const i = TRI[3 * t], j = TRI[3 * t + 1], l = TRI[3 * t + 2];
      const ax = q[3 * j] - q[3 * i], ay = q[3 * j + 1] - q[3 * i + 1], az = q[3 * j + 2] - q[3 * i + 2];
      const bx = q[3 * l] - q[3 * i], by = q[3 * l + 1] - q[3 * i + 1], bz = q[3 * l + 2] - q[3 * i + 2];
      const nx = ay * bz - az * by, ny = az * bx - ax * bz, nz = ax * by - ay * bx;
      const shade = 0.25 + 0.7 * Math.abs(nz) / (Math.hypot(nx, ny, nz) || 1);
      const g = Math.round(200 * shade);
      ctx.fillStyle = "rgb(" + g + "," + Math.round(g * 0.93) + "," + Math.round(g * 0.86) + ")";
      ctx.beginPath();
      ctx.moveTo(W / 2 + k * q[3 * i], H / 2 + k * q[3 * i + 1]);
      ctx.lineTo(W / 2 + k * q[3 * j], H / 2 + k * q[3 * j + 1]);
      ctx.lineTo(W / 2 + k * q[3 * l], H / 2 + k * q[3 * l + 1]);
      ctx.closePath(); ctx.fill(); ctx.stroke();
    }
  }

  let dragging = null;
  meshView.addEventListener("pointerdown", (e) => { dragging = [e.clientX, e.clientY]; meshView.setPointerCapture(e.pointerId); });
  meshView.addEventListener("pointermove", (e) => {
    if (!dragging) return;
    state.yaw += 0.01 * (e.clientX - dragging[0]);
    state.pitch -= 0.01 * (e.clientY - dragging[1]);
    dragging = [e.clientX, e.clientY];
    draw();
  });
  meshView.addEventListener("pointerup", () => { dragging = null; });
  meshView.addEventListener("dblclick", () => { state.yaw = 0; state.pitch = 0; draw(); });

  // --- sliders of the units -----------------------------------------------------------------------
  function fmt(x, d) { return x === null || x === undefined ? "–" : Number(x).toFixed(d); }

  function buildSliders(kind, group, container) {
    const values = kind === "s" ? state.s : state.a;
    let bound = 1;
    for (const f of D.frames) for (const x of f[kind]) bound = Math.max(bound, Math.ceil(Math.abs(x) * 1.25 * 10) / 10);
    group.names.forEach((name, k) => {
      const id = "unit-" + kind + "-" + group.ids[k].replace(/[^A-Za-z0-9_-]/g, "_");
      const label = document.createElement("label");
      label.htmlFor = id; label.title = name;
      const named = name.replace(/\s+/g, "").toUpperCase().startsWith(group.ids[k].toUpperCase());
      label.textContent = named ? name : group.ids[k] + " " + name;
      const input = document.createElement("input");
      Object.assign(input, { type: "range", id: id, min: -bound, max: bound, step: 0.01, value: values[k] });
      input.dataset.unit = group.ids[k];
      const out = document.createElement("output");
      out.htmlFor = id;
      input.addEventListener("input", () => { values[k] = Number(input.value); out.textContent = fmt(values[k], 2); draw(); });
      container.append(label, input, out);
      sliders[kind].push([input, out, label, group.ids[k], label.textContent]);
    });
  }

  function syncSliders() {
    for (const kind of ["s", "a"]) {
      const values = kind === "s" ? state.s : state.a;
      sliders[kind].forEach(([input, out], k) => { input.value = values[k]; out.textContent = fmt(values[k], 2); });
    }
  }

  // a unit the landmarks leave undetermined (its standard error above its typical range): marked, its value the prior's
  function markUndetermined(ids) {
    const off = new Set(ids || []);
    for (const kind of ["s", "a"]) {
      for (const [input, out, label, id, text] of sliders[kind]) {
        const u = off.has(id);
        label.classList.toggle("undetermined", u); out.classList.toggle("undetermined", u);
        label.textContent = u ? text + " (not determined)" : text;
        label.title = u ? text + ": not determined by these landmarks for this face" : text;
      }
    }
  }

  // --- frames ---------------------------------------------------------------------------------------
  function setFrame(index) {
    const n = D.frames.length;
    state.frame = Math.max(0, Math.min(n - 1, index | 0));
    const f = D.frames[state.frame];
    state.s.set(f.s); state.a.set(f.a);
    $("frame-slider").value = state.frame;
    $("frame-label").textContent = f.label + (f.time_s === null ? "" : "  " + fmt(f.time_s, 2) + " s") + "  (" + (state.frame + 1) + "/" + n + ")";
    $("info-label").textContent = f.label;
    $("info-eflip").textContent = f.e_flip === null ? "–" : String(f.e_flip);
    $("info-error").textContent = f.error_px === null ? "–" : fmt(f.error_px, 2) + " px (reprojection RMSE)";
    $("info-pose").textContent = f.pose_deg ? f.pose_deg.map((x) => fmt(x, 1)).join(" / ") + " deg" : "–";
    const own = f.image === null || !FRAMES.length ? null : FRAMES[f.image].frame;
    $("info-image").textContent = own === null ? (FRAMES.length ? "–" : (D.image ? "the photo" : "–"))
      : "video frame " + own + (f.label === "frame " + own ? "" : " (the nearest embedded one)");
    syncSliders();
    markUndetermined(f.undetermined);
    draw();
  }

  let lastTick = null;
  function tick(now) {
    if (!state.playing) return;
    const f = D.frames[state.frame], next = D.frames[state.frame + 1];
    if (!next) { state.playing = false; $("play").textContent = "Play"; return; }
    const dt = (next.time_s !== null && f.time_s !== null) ? (next.time_s - f.time_s) * 1000 : 40;
    if (lastTick === null) lastTick = now;
    if (now - lastTick >= dt) { lastTick = now; setFrame(state.frame + 1); }
    requestAnimationFrame(tick);
  }
  $("play").addEventListener("click", () => {
    state.playing = !state.playing;
    $("play").textContent = state.playing ? "Pause" : "Play";
    if (state.playing) {
      if (state.frame === D.frames.length - 1) setFrame(0);
      lastTick = null; requestAnimationFrame(tick);
    }
  });
  $("frame-slider").addEventListener("input", (e) => setFrame(Number(e.target.value)));
  $("reset").addEventListener("click", () => setFrame(state.frame));

  function draw() {
    const v = deform(state.s, state.a);
    drawPhoto(v);
    drawMesh(v);
  }

  // --- start ------------------------------------------------------------------------------------------
  $("title").textContent = D.title;
  $("notes").textContent = D.notes.join("; ");
  $("n-shape").textContent = "(" + M.shape.names.length + ")";
  $("n-animation").textContent = "(" + M.animation.names.length + ")";
  buildSliders("s", M.shape, $("shape-units"));
  buildSliders("a", M.animation, $("animation-units"));
  if (D.kind === "track") {
    $("track-controls").hidden = false;
    $("frame-slider").max = D.frames.length - 1;
  }
  layoutPhoto();
  function start() { setFrame(0); document.body.dataset.ready = "1"; }
  window.candidefitView = { data: D, state: state, setFrame: setFrame, deform: deform, project: project };
  const first = D.frames[0].image;
  if (FRAMES.length && first !== null) {
    const img = frameImage(first, start);
    img.addEventListener("error", start);
  } else if (D.image) {
    const img = new Image();
    img.onload = () => { img.ready = true; state.image = img; start(); };
    img.onerror = () => { $("notes").textContent += " the photo could not be decoded"; start(); };
    img.src = D.image.src;
  } else {
    start();
  }
})();
