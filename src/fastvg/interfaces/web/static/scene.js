// fastvg page: grounding on the video (boxes of what the agent found; click or drag to point).
//
// A separate file from app.js, with a small hook. app.js (or any page) uses it so:
//
//   <script src="/static/scene.js"></script>                 (before app.js)
//   const scene = FastvgScene.attach(view);                  // view: the <canvas> the video is drawn on
//   ... in draw(), after the frame and the guesses:  scene.draw(ctx);
//   ... when sending an utterance with a frame captured at w x h pixels:
//         Object.assign(fields, scene.takePointing(w, h));   // {} or {x, y} or {box: "x0,y0,x1,y1"}
//   ... with every reply:                                   scene.showReply(reply, w, h);
//   ... to draw every learned object found (optional):     scene.showDetections(json.detections, w, h);
//   ... or let it ask the server itself, every ms:          scene.detectLoop(captureBlob, 1500);
//
// Coordinates: the user clicks on the canvas; takePointing converts to pixels of the frame that is
// sent (w x h, the size of the captured image), which is what POST /api/chat's x, y, box fields and
// POST /api/locate / detect's boxes are in. A click is a point, a drag (more than 6 canvas pixels) a
// box (clipped to the picture). The pointing is for one utterance: takePointing clears it; Escape
// clears it too. With the keyboard: focus the picture, move the point with the arrow keys, Enter asks
// (see attach). On a touch screen a tap is a point and a drag a box: the picture does not scroll the
// page with one finger (touch-action: pinch-zoom; two fingers still zoom). scene.clear() forgets the
// boxes and the pointing: call it when the picture is another one (a new camera, an image shown).
"use strict";

(function (global) {
  const DRAG_MIN = 6;
  const COLOURS = ["#1769e0", "#e0562a", "#1f9d55", "#b7791f", "#805ad5", "#d53f8c"];

  function attach(canvas, options = {}) {
    const keepMs = options.keepMs ?? 4000;  // how long boxes from a reply stay drawn
    let pointing = null;      // {x, y} or {x0, y0, x1, y1}, in canvas pixels
    let dragging = null;
    let cursor = null;        // the last point ({x, y}): where the arrow keys move from and Enter asks about
    let shown = [];           // [{label, score, box (canvas pixels), focus}]
    let shownAt = 0;

    const announce = options.announce || (() => {});
    // canvas pixels of a pointer event, clipped to the picture (a drag goes on past its edge)
    function canvasXY(ev) {
      const r = canvas.getBoundingClientRect();
      const x = (ev.clientX - r.left) * canvas.width / r.width, y = (ev.clientY - r.top) * canvas.height / r.height;
      return [Math.min(canvas.width - 1, Math.max(0, x)), Math.min(canvas.height - 1, Math.max(0, y))];
    }

    canvas.addEventListener("pointerdown", (ev) => {
      if (ev.button !== undefined && ev.button !== 0) return;  // a right click is the context menu, not a point
      const [x, y] = canvasXY(ev);
      dragging = { x0: x, y0: y, x1: x, y1: y };
      canvas.setPointerCapture?.(ev.pointerId);
    });
    canvas.addEventListener("pointermove", (ev) => {
      if (!dragging) return;
      const [x, y] = canvasXY(ev);
      dragging.x1 = x; dragging.y1 = y;
    });
    canvas.addEventListener("pointerup", () => {
      if (!dragging) return;
      const d = dragging;
      dragging = null;
      const big = Math.abs(d.x1 - d.x0) > DRAG_MIN && Math.abs(d.y1 - d.y0) > DRAG_MIN;
      pointing = big ? { x0: Math.min(d.x0, d.x1), y0: Math.min(d.y0, d.y1), x1: Math.max(d.x0, d.x1),
                         y1: Math.max(d.y0, d.y1) }
                     : { x: d.x0, y: d.y0 };
      cursor = big ? { x: (pointing.x0 + pointing.x1) / 2, y: (pointing.y0 + pointing.y1) / 2 } : { ...pointing };
      canvas.dispatchEvent(new CustomEvent("fastvg-point", { detail: { ...pointing } }));
      announce(big ? `A box around ${placeWords(cursor.x, cursor.y)} of the picture.`
                   : `Pointing at ${placeWords(cursor.x, cursor.y)} of the picture.`);
    });
    // the browser took the gesture (a scroll, a second finger): no point, no box
    canvas.addEventListener("pointercancel", () => { dragging = null; });
    global.addEventListener?.("keydown", (ev) => { if (ev.key === "Escape") { pointing = null; cursor = null; } });
    canvas.style.cursor = "crosshair";
    canvas.style.touchAction = "pinch-zoom";  // a one-finger drag on the picture makes a box, not a scroll

    // Pointing without a mouse: the picture takes focus; the arrow keys move the point (from the last
    // point, else the centre; a 20th of the picture a press, Shift an 80th), Enter asks "What is this?"
    // about it (the "fastvg-ask" event; the point stays for the next Enter, as announced), Escape clears
    // it. options.announce(text) tells a screen reader where it is (a click or a drag is announced too).
    const KEY_STEPS = { ArrowLeft: [-1, 0], ArrowRight: [1, 0], ArrowUp: [0, -1], ArrowDown: [0, 1] };
    if (canvas.tabIndex === undefined || canvas.tabIndex < 0) canvas.tabIndex = 0;
    function placeWords(x, y) {
      const col = x < canvas.width / 3 ? "left" : x > 2 * canvas.width / 3 ? "right" : "middle";
      const row = y < canvas.height / 3 ? "top" : y > 2 * canvas.height / 3 ? "bottom" : "middle";
      if (col === "middle" && row === "middle") return "the middle";
      if (row === "middle") return `the ${col}`;
      return col === "middle" ? `the ${row}` : `the ${row} ${col}`;
    }
    canvas.addEventListener("keydown", (ev) => {
      const step = KEY_STEPS[ev.key];
      if (step) {
        ev.preventDefault?.();  // the arrows move the point, not the page
        const at = cursor || { x: canvas.width / 2, y: canvas.height / 2 };
        const div = ev.shiftKey ? 80 : 20;
        const x = Math.min(canvas.width - 1, Math.max(0, at.x + step[0] * canvas.width / div));
        const y = Math.min(canvas.height - 1, Math.max(0, at.y + step[1] * canvas.height / div));
        pointing = { x, y };
        cursor = { x, y };
        canvas.dispatchEvent(new CustomEvent("fastvg-point", { detail: { ...pointing } }));
        announce(`Pointing at ${placeWords(x, y)} of the picture. Enter asks what is there.`);
      } else if (ev.key === "Enter" || ev.key === " ") {
        ev.preventDefault?.();
        if (!pointing) pointing = cursor ? { ...cursor } : { x: canvas.width / 2, y: canvas.height / 2 };
        canvas.dispatchEvent(new CustomEvent("fastvg-ask", { detail: { ...pointing } }));
      } else if (ev.key === "Escape" && (pointing || cursor)) {
        pointing = null;
        cursor = null;
        announce("Pointing cleared.");
      }
    });

    // frame pixels (w x h) <-> canvas pixels
    const toFrame = (v, w, h, axis) => axis === "x" ? v * w / canvas.width : v * h / canvas.height;
    const toCanvas = (box, w, h) => [box[0] * canvas.width / w, box[1] * canvas.height / h,
                                     box[2] * canvas.width / w, box[3] * canvas.height / h];

    function takePointing(w, h) {
      const p = pointing;
      pointing = null;
      if (!p) return {};
      if ("x" in p) return { x: Math.round(toFrame(p.x, w, h, "x")), y: Math.round(toFrame(p.y, w, h, "y")) };
      const b = [toFrame(p.x0, w, h, "x"), toFrame(p.y0, w, h, "y"), toFrame(p.x1, w, h, "x"),
                 toFrame(p.y1, w, h, "y")].map(Math.round);
      return { box: b.join(",") };
    }

    function showDetections(detections, w, h, focusLabel = null) {
      shown = (detections || []).map((d) => ({ label: d.label, score: d.score, box: toCanvas(d.box, w, h),
                                               focus: d.label === focusLabel }));
      shownAt = performance.now();
    }

    // a reply without a box takes the last reply's boxes away: they were about another question
    function showReply(reply, w, h) {
      if (reply && reply.detections && reply.detections.length) showDetections(reply.detections, w, h, reply.label);
      else if (reply && reply.box) showDetections([{ label: reply.label || "?", score: reply.confidence || 0,
                                                     box: reply.box }], w, h, reply.label);
      else shown = [];
    }

    // another picture: the boxes and the point were about the one before
    function clear() {
      shown = [];
      pointing = null;
      cursor = null;
      dragging = null;
    }

    function draw(ctx) {
      ctx.save();
      ctx.lineWidth = 2;
      ctx.font = "14px system-ui, sans-serif";
      if (performance.now() - shownAt < keepMs) {
        shown.forEach((d, i) => {
          const [x0, y0, x1, y1] = d.box;
          const colour = COLOURS[i % COLOURS.length];
          ctx.strokeStyle = colour;
          ctx.lineWidth = d.focus ? 4 : 2;
          ctx.strokeRect(x0, y0, x1 - x0, y1 - y0);
          const text = `${d.label.replace(/_/g, " ")} ${d.score.toFixed(2)}`;
          const tw = ctx.measureText(text).width + 8;
          ctx.fillStyle = colour;
          ctx.fillRect(x0, Math.max(0, y0 - 20), tw, 20);
          ctx.fillStyle = "#fff";
          ctx.fillText(text, x0 + 4, Math.max(14, y0 - 5));
        });
      }
      // the point being made, the one the next utterance is about, or (while the picture has the focus) the
      // keyboard's point, which Enter asks about again
      const p = dragging || pointing || (global.document?.activeElement === canvas ? cursor : null);
      if (p) {
        ctx.strokeStyle = "#fff";
        ctx.setLineDash([5, 4]);
        if ("x" in p) {
          ctx.beginPath();
          ctx.arc(p.x, p.y, 10, 0, 2 * Math.PI);
          ctx.moveTo(p.x - 16, p.y); ctx.lineTo(p.x + 16, p.y);
          ctx.moveTo(p.x, p.y - 16); ctx.lineTo(p.x, p.y + 16);
          ctx.stroke();
        } else {
          ctx.strokeRect(p.x0, p.y0, p.x1 - p.x0, p.y1 - p.y0);
        }
        ctx.setLineDash([]);
      }
      ctx.restore();
    }

    // captureBlob(): Promise<[Blob, width, height] | null>, the frame to look at; headers(): auth headers
    async function detectLoop(captureBlob, everyMs = 1500, headers = () => ({})) {
      for (;;) {
        const t0 = performance.now();
        try {
          const got = await captureBlob();
          if (got) {
            const [blob, w, h] = got;
            const form = new FormData();
            form.append("image", blob, "frame.jpg");
            const r = await fetch("/api/detect", { method: "POST", body: form, headers: headers() });
            if (r.ok) showDetections((await r.json()).detections, w, h);
          }
        } catch (e) { /* the next round tries again */ }
        await new Promise((ok) => setTimeout(ok, Math.max(0, everyMs - (performance.now() - t0))));
      }
    }

    return { takePointing, showDetections, showReply, clear, draw, detectLoop,
             get pointing() { return pointing ? { ...pointing } : null; },
             // the boxes drawn now (canvas pixels), for the page's tests
             get boxes() { return performance.now() - shownAt < keepMs ? shown.map((d) => ({ label: d.label, box: [...d.box] })) : []; } };
  }

  global.FastvgScene = { attach, COLOURS };  // COLOURS[i]: the i-th box of a reply (the browser test finds them)
})(typeof window !== "undefined" ? window : globalThis);
