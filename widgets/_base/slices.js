// The slice viewer's browser side (widgets/_base/slices.py, an anywidget).
//
// The kernel sends each view's picture as raw RGB bytes (one pixel per voxel) with its geometry;
// this module draws them on an HTML canvas with the overlays (crosshair, seed circles, the brush
// ring, the scissors outline, the A/P/L/R/S/I letters) and does zoom (Ctrl/Alt + wheel at the
// mouse), pan (middle drag, Ctrl + left drag) and the crosshair's lines itself, at once. It sends
// the kernel what it must know: the mouse over a view in picture pixels (row, col), the keys, and
// the zoomed or panned view limits (trait `limits`, mm, as (x0, x1), (y0, y1) from the left and
// bottom edges; a flipped axis runs backwards).

const ZOOM_STEP = 1.25;
const CROSS = "rgba(64, 192, 255, 0.7)";
const LETTER = "#ffc040";

// The pane rectangles in canvas pixels for 1 or 3 views (the large view left, two small ones right).
function rects(n, w, h) {
  if (n !== 3) return [[0, 0, w, h], null, null];
  const big = Math.round((w * 2) / 3);
  const half = Math.round(h / 2);
  return [[0, 0, big, h], [big, 0, w - big, half], [big, half, w - big, h - half]];
}

// Where a view's limits land in its rectangle: equal mm per pixel on both axes, centred (matplotlib's
// aspect "equal" with an adjustable box). Returns the box and the mm -> canvas pixel mapping.
function layout(rect, lim) {
  const [rx, ry, rw, rh] = rect;
  const [[x0, x1], [y0, y1]] = lim;
  const s = Math.min(rw / Math.abs(x1 - x0), rh / Math.abs(y1 - y0));
  const bw = s * Math.abs(x1 - x0), bh = s * Math.abs(y1 - y0);
  const bx = rx + (rw - bw) / 2, by = ry + (rh - bh) / 2;
  const ax = bw / (x1 - x0), ay = bh / (y1 - y0); // y1 at the top: screen y grows towards y0
  return {
    box: [bx, by, bw, bh],
    a: ax, d: -ay, e: bx - x0 * ax, f: by + y1 * ay,
    toMM: (px, py) => [x0 + (px - bx) / ax, y1 - (py - by) / ay],
  };
}

// (row, col, depth) of voxel (i, j, k) in a plane's picture, as ctkit.render.index_to_plane.
function toPlane(size, plane, ijk) {
  const [i, j, k] = ijk, nz = size[2];
  if (plane === "axial") return [j, i];
  if (plane === "coronal") return [nz - 1 - k, i];
  return [nz - 1 - k, j];
}

// Voxel (i, j, k) under pixel (row, col) of slice `index`, clamped, as ctkit.render.plane_voxel.
function toVoxel(size, plane, index, row, col) {
  const nz = size[2];
  const v = plane === "axial" ? [col, row, index]
    : plane === "coronal" ? [col, index, nz - 1 - row] : [index, col, nz - 1 - row];
  return v.map((x, a) => Math.min(Math.max(Math.floor(x + 0.5), 0), size[a] - 1));
}

function zoomAxis([a, b], c, f, full) {
  const a2 = c + (a - c) / f, b2 = c + (b - c) / f;
  if (Math.abs(b2 - a2) >= Math.abs(full[1] - full[0])) return [full[0], full[1]];
  return [a2, b2];
}

function panAxis([a, b], shift, full) {
  a += shift; b += shift;
  const lo = Math.min(...full), hi = Math.max(...full), c = (a + b) / 2;
  const c2 = Math.min(Math.max(c, lo), hi);
  return [a + c2 - c, b + c2 - c];
}

function bytesOf(v) {
  if (!v) return null;
  if (v instanceof Uint8Array) return v;
  if (v instanceof ArrayBuffer) return new Uint8Array(v);
  return new Uint8Array(v.buffer, v.byteOffset, v.byteLength); // a DataView
}

function keyName(ev) {
  const names = { ArrowUp: "up", ArrowDown: "down", PageUp: "pageup", PageDown: "pagedown" };
  let k = names[ev.key] || ev.key.toLowerCase();
  if (ev.metaKey && k !== "meta") k = "cmd+" + k;
  if (ev.ctrlKey && k !== "control") k = "ctrl+" + k;
  return k;
}

function render({ model, el }) {
  const cv = document.createElement("canvas");
  cv.tabIndex = 0;
  cv.style.display = "block";
  cv.style.outline = "none";
  cv.style.cursor = "crosshair";
  cv.dataset.pictures = "0"; // pictures of the large view received and drawn (browser tests watch it)
  cv.setAttribute("data-jp-suppress-context-menu", ""); // the right button is the window drag, not Lab's menu
  cv.setAttribute("data-lm-suppress-shortcuts", "true"); // the keys are the viewer's, not the notebook's
  cv.setAttribute("data-p-suppress-shortcuts", "true");
  el.appendChild(cv);
  const ctx = cv.getContext("2d");
  const off = [0, 1, 2].map(() => document.createElement("canvas"));
  const drawn = [null, null, null]; // the picture (the model's value) each offscreen canvas holds
  let cross = null; // the crosshair's (row, col) per pane drawn at once after a click
  let gesture = null, frame = 0, pendingMove = null;
  let predicted = null; // the slice shown from the kernel's slices ahead, until its own frame comes

  const panes = () => model.get("panes");
  const limits = () => model.get("limits");

  function size() {
    const w = model.get("width"), h = model.get("height"), r = window.devicePixelRatio || 1;
    if (cv.width !== Math.round(w * r) || cv.height !== Math.round(h * r)) {
      cv.width = Math.round(w * r); cv.height = Math.round(h * r);
      cv.style.width = w + "px"; cv.style.height = h + "px";
    }
    return [w, h, r];
  }

  function decode(n, b, p) {
    const c = off[n];
    c.width = p.cols; c.height = p.rows;
    const g = c.getContext("2d"), img = g.createImageData(p.cols, p.rows), d = img.data;
    for (let s = 0, t = 0; s < b.length; s += 3, t += 4) {
      d[t] = b[s]; d[t + 1] = b[s + 1]; d[t + 2] = b[s + 2]; d[t + 3] = 255;
    }
    g.putImageData(img, 0, 0);
  }

  function picture(n, p) {
    const v = model.get("pic" + n);
    if (drawn[n] !== v) { // a new picture from the kernel
      const b = bytesOf(v);
      if (!b || b.length !== p.rows * p.cols * 3) return null;
      decode(n, b, p);
      drawn[n] = v;
      if (n === 0) { cv.dataset.pictures = String(Number(cv.dataset.pictures) + 1); predicted = null; }
    }
    return off[n];
  }

  // a key or the wheel steps the large view's slice: show the slice rendered ahead, if the kernel sent it
  function predict(step) {
    const p = panes()[0], a = model.get("ahead");
    if (!p || !a || a.plane !== p.plane || !step) return;
    const target = (predicted ?? p.index) + step;
    const name = target === a.lo ? "ahead_lo" : target === a.hi ? "ahead_hi" : null;
    const b = name && bytesOf(model.get(name));
    if (!b || b.length !== p.rows * p.cols * 3) return;
    picture(0, p); // the kernel's latest first, so that it does not come over the prediction
    decode(0, b, p);
    predicted = target;
    redraw();
  }

  function dash(style) {
    return style === "--" || style === "dashed" ? [6, 4] : style === ":" || style === "dotted" ? [2, 3] : [];
  }

  function draw() {
    frame = 0;
    const [w, h, r] = size();
    ctx.setTransform(r, 0, 0, r, 0, 0);
    ctx.fillStyle = "black";
    ctx.fillRect(0, 0, w, h);
    const ps = panes(), lims = limits(), rs = rects(model.get("n_panes"), w, h);
    ps.forEach((p, n) => {
      if (!p || !rs[n] || !lims[n]) return;
      const L = layout(rs[n], lims[n]);
      const [bx, by, bw, bh] = L.box;
      ctx.save();
      ctx.beginPath(); ctx.rect(bx, by, bw, bh); ctx.clip();
      const pic = picture(n, p);
      const mm = () => ctx.setTransform(r * L.a, 0, 0, r * L.d, r * L.e, r * L.f);
      const px = () => ctx.setTransform(r, 0, 0, r, 0, 0);
      if (pic) {
        mm();
        ctx.imageSmoothingEnabled = false;
        // drawImage wants positive sizes: mirror the transform for flipped axes
        ctx.drawImage(pic, -0.5 * p.cmm, -0.5 * p.rmm, p.cols * p.cmm, p.rows * p.rmm);
        px();
      }
      const rc = (cross && cross[n]) || p.cross;
      if (rc) {
        ctx.strokeStyle = CROSS; ctx.lineWidth = 1; ctx.setLineDash([4, 3]);
        ctx.beginPath();
        mm();
        const y = rc[0] * p.rmm, x = rc[1] * p.cmm;
        const [[x0, x1], [y0, y1]] = lims[n];
        ctx.moveTo(x0, y); ctx.lineTo(x1, y); ctx.moveTo(x, y0); ctx.lineTo(x, y1);
        px();
        ctx.stroke();
      }
      if (n === 0) {
        const ring = (row, col, rad, colour, style, width) => {
          ctx.strokeStyle = colour; ctx.lineWidth = width; ctx.setLineDash(dash(style));
          ctx.beginPath(); mm();
          ctx.ellipse(col * p.cmm, row * p.rmm, rad, rad, 0, 0, 2 * Math.PI);
          px(); ctx.stroke();
        };
        if (predicted === null) { // the seed circles are the kernel's slice's
          for (const [row, col, rad, colour, style] of model.get("circles")) ring(row, col, rad, colour, style, 1.5);
        }
        const cur = model.get("cursor");
        if (cur) ring(cur[0], cur[1], cur[2], cur[3], "-", 1.2);
        const ol = model.get("outline");
        if (ol && ol.length) {
          ctx.strokeStyle = "#40e0ff"; ctx.lineWidth = 1.5; ctx.setLineDash([]);
          ctx.beginPath(); mm();
          ol.forEach(([row, col], k) => (k ? ctx.lineTo : ctx.moveTo).call(ctx, col * p.cmm, row * p.rmm));
          px(); ctx.stroke();
        }
      }
      ctx.restore();
      ctx.font = "bold 14px sans-serif"; ctx.fillStyle = LETTER; ctx.setLineDash([]);
      const t = p.letters || {};
      ctx.textAlign = "left"; ctx.textBaseline = "middle"; ctx.fillText(t.left || "", bx + 3, by + bh / 2);
      ctx.textAlign = "right"; ctx.fillText(t.right || "", bx + bw - 3, by + bh / 2);
      ctx.textAlign = "center"; ctx.textBaseline = "top"; ctx.fillText(t.top || "", bx + bw / 2, by + 2);
      ctx.textBaseline = "bottom"; ctx.fillText(t.bottom || "", bx + bw / 2, by + bh - 2);
    });
  }

  // one draw after the changes of one message (or one mouse event), before the browser paints its next frame
  const redraw = () => {
    if (frame) return;
    frame = 1;
    queueMicrotask(draw);
  };

  // the pane and picture pixel under a mouse event (row, col null off the picture)
  function where(ev) {
    const b = cv.getBoundingClientRect(), x = ev.clientX - b.left, y = ev.clientY - b.top;
    const ps = panes(), lims = limits(), rs = rects(model.get("n_panes"), model.get("width"), model.get("height"));
    for (let n = 0; n < 3; n++) {
      const p = ps[n], q = rs[n];
      if (!p || !q || !lims[n] || x < q[0] || x >= q[0] + q[2] || y < q[1] || y >= q[1] + q[3]) continue;
      const L = layout(q, lims[n]), [bx, by, bw, bh] = L.box;
      if (x < bx || x >= bx + bw || y < by || y >= by + bh) return { n: null, x, y };
      const [mx, my] = L.toMM(x, y), row = my / p.rmm, col = mx / p.cmm;
      const on = row >= -0.5 && row <= p.rows - 0.5 && col >= -0.5 && col <= p.cols - 0.5;
      return { n, x, y, mx, my, L, row: on ? row : null, col: on ? col : null };
    }
    return { n: null, x, y };
  }

  function mods(ev) {
    const m = [];
    if (ev.ctrlKey) m.push("ctrl");
    if (ev.altKey) m.push("alt");
    if (ev.shiftKey) m.push("shift");
    if (ev.metaKey) m.push("cmd");
    return m;
  }

  function send(kind, ev, w, extra) {
    model.send(Object.assign({
      type: "mouse", kind, pane: w.n, row: w.row ?? null, col: w.col ?? null, x: w.x, y: w.y,
      button: ev.button + 1, buttons: ev.buttons, modifiers: mods(ev),
    }, extra || {}));
  }

  function setLimits(n, lim) {
    const all = limits().slice();
    all[n] = lim;
    model.set("limits", all); // drawn at once, sent to the kernel
    redraw();
    model.save_changes();
  }

  function zoomAt(w, factor) {
    const p = panes()[w.n], lim = limits()[w.n];
    const [[x0, x1], [y0, y1]] = lim;
    if (factor > 1) { // at least 4 pixels across
      const smallest = Math.min(Math.abs(x1 - x0), Math.abs(y1 - y0));
      factor = Math.max(1, Math.min(factor, smallest / (4 * Math.max(p.rmm, p.cmm))));
    }
    let xl = zoomAxis(lim[0], w.mx, factor, p.full[0]), yl = zoomAxis(lim[1], w.my, factor, p.full[1]);
    if ((xl[0] === p.full[0][0] && xl[1] === p.full[0][1]) || (yl[0] === p.full[1][0] && yl[1] === p.full[1][1])) {
      [xl, yl] = p.full;
    }
    setLimits(w.n, [xl, yl]);
  }

  // the crosshair drawn at once where a left click puts it (the kernel moves the slices)
  function crossAt(w) {
    const size = model.get("volume_size"), ps = panes();
    if (!size || w.row === null) return;
    const p = ps[w.n], ijk = toVoxel(size, p.plane, p.index, w.row, w.col);
    cross = ps.map((q) => (q && q.cross ? toPlane(size, q.plane, ijk) : null));
    if (w.n === 0 && model.get("n_panes") !== 3) cross = null;
    redraw();
  }

  cv.addEventListener("contextmenu", (ev) => { ev.preventDefault(); ev.stopPropagation(); });
  cv.addEventListener("wheel", (ev) => {
    const w = where(ev);
    if (w.n === null || w.row === null) return;
    ev.preventDefault();
    const step = ev.deltaY < 0 ? 1 : ev.deltaY > 0 ? -1 : 0;
    if (!step) return;
    if (ev.ctrlKey || ev.altKey || ev.metaKey) zoomAt(w, Math.pow(ZOOM_STEP, step));
    else {
      if (w.n === 0) predict(step);
      send("scroll", ev, w, { step, button: 0 });
    }
  }, { passive: false });

  cv.addEventListener("mousedown", (ev) => {
    cv.focus({ preventScroll: true });
    const w = where(ev);
    if (w.n === null || w.row === null) return;
    ev.preventDefault();
    if (ev.button === 1 || (ev.button === 0 && ev.ctrlKey)) {
      gesture = { n: w.n, L: w.L, start: [w.x, w.y], lim: limits()[w.n] };
      return;
    }
    if (ev.button === 0) crossAt(w);
    send("press", ev, w);
  });

  function move(ev) {
    const w = where(ev);
    if (gesture && !(ev.buttons & 5)) gesture = null; // the button came up outside the canvas
    if (gesture) {
      const a = gesture.L.toMM(...gesture.start), b = gesture.L.toMM(w.x, w.y), full = panes()[gesture.n].full;
      setLimits(gesture.n, [panAxis(gesture.lim[0], a[0] - b[0], full[0]), panAxis(gesture.lim[1], a[1] - b[1], full[1])]);
      return;
    }
    if (ev.buttons & 1) { send("move", ev, w); return; } // a stroke: every point counts
    const first = pendingMove === null;
    pendingMove = [ev, w]; // otherwise the latest position once a frame
    if (first) {
      requestAnimationFrame(() => { const m = pendingMove; pendingMove = null; send("move", m[0], m[1]); });
    }
  }
  cv.addEventListener("mousemove", move);
  cv.addEventListener("mouseup", (ev) => {
    if (gesture) { gesture = null; return; }
    send("release", ev, where(ev));
  });
  cv.addEventListener("mouseleave", (ev) => {
    if (gesture) return;
    send("leave", ev, { n: null, x: 0, y: 0 });
  });
  cv.addEventListener("keydown", (ev) => {
    const k = keyName(ev);
    if (["shift", "control", "alt", "meta"].includes(k)) return;
    if (["up", "down", "pageup", "pagedown"].includes(k) || k.endsWith("+z")) ev.preventDefault();
    ev.stopPropagation(); // JupyterLab's notebook keys (1, 2, 3, a, c...) stay out of it
    predict(k === "up" || k === "pageup" ? 1 : k === "down" || k === "pagedown" ? -1 : 0);
    model.send({ type: "key", key: k });
  });

  const fromKernel = () => { cross = null; redraw(); };
  for (const name of ["panes", "pic0", "pic1", "pic2", "n_panes", "width", "height"]) model.on("change:" + name, fromKernel);
  for (const name of ["circles", "cursor", "outline"]) model.on("change:" + name, redraw);
  model.on("change:limits", redraw);
  draw();
  return () => {};
}

export default { render };
