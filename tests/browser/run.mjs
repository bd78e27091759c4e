// Drives the calibration client in headless Chromium (Debian's /usr/bin/chromium, never a
// downloaded browser) against a running `xrcal serve --demo`. `server/tests/browser.rs` starts
// the server, runs this script and then checks on the server's side what the browser did (the
// edit log, the delivered result): this script only acts and reports.
//
//   node tests/browser/run.mjs desktop|xr|selftest
//
// Environment: XRCAL_URL (http://127.0.0.1:PORT), XRCAL_JOB, XRCAL_STAFF_TOKEN, XRCAL_OUT (a
// folder for screenshots and the report). The report (JSON) is written to $XRCAL_OUT/<scenario>.json.

import { chromium } from 'playwright-core';
import { mkdtempSync, writeFileSync, mkdirSync } from 'node:fs';
import { tmpdir } from 'node:os';
import { join, dirname } from 'node:path';
import { fileURLToPath } from 'node:url';

const here = dirname(fileURLToPath(import.meta.url));
const scenario = process.argv[2];
const base = process.env.XRCAL_URL;
const jobId = process.env.XRCAL_JOB;
const staffToken = process.env.XRCAL_STAFF_TOKEN;
const out = process.env.XRCAL_OUT;
mkdirSync(out, { recursive: true });

const CHROMIUM_ARGS = [
  '--headless', '--no-sandbox', '--disable-gpu', '--disable-quic', '--no-first-run',
  '--disable-background-networking', '--disable-component-update', '--disable-sync',
  '--use-angle=swiftshader', '--enable-unsafe-swiftshader',
];

const log = (...args) => console.error(`[${scenario}]`, ...args);
const sleep = (ms) => new Promise((resolve) => setTimeout(resolve, ms));

/** Where the scenario's time goes: each step's end, in seconds from the start (the report's
 * `timeline`, printed by the Rust test). */
const started = Date.now();
const timeline = [];
const mark = (step) => timeline.push({ step, at_s: (Date.now() - started) / 1000 });

async function launch({ xr }) {
  const profile = mkdtempSync(join(tmpdir(), 'xrcal-chromium-'));
  const context = await chromium.launchPersistentContext(profile, {
    executablePath: process.env.XRCAL_CHROMIUM || '/usr/bin/chromium',
    args: CHROMIUM_ARGS,
    viewport: { width: 1280, height: 800 },
  });
  if (xr) {
    // IWER emulates a Quest 3 with Touch controllers; only the test injects it, the page has
    // no emulation code. forceInstall: Chromium's own navigator.xr says immersive-vr is
    // unsupported without a headset.
    await context.addInitScript({ path: join(here, '../node_modules/iwer/build/iwer.min.js') });
    await context.addInitScript(() => {
      const device = new IWER.XRDevice(IWER.metaQuest3);
      device.stereoEnabled = true;
      device.installRuntime({ forceInstall: true });
      window.__xrDevice = device;
    });
  }
  const page = context.pages()[0] || (await context.newPage());
  page.on('console', (message) => {
    if (message.type() === 'error' || message.type() === 'warning') log('console:', message.text());
  });
  page.on('pageerror', (error) => log('page error:', error.message));
  return { context, page };
}

async function state(page) {
  return JSON.parse(await page.evaluate(() => window.xrcal.debug_state()));
}

async function waitFor(page, predicate, what, timeoutMs = 30000) {
  const started = Date.now();
  for (;;) {
    const current = await state(page);
    if (predicate(current)) return current;
    if (Date.now() - started > timeoutMs) {
      const { frames, xr } = current;
      const xrFrames = xr ? xr.frames : null;
      throw new Error(`timed out waiting for ${what}; frames ${JSON.stringify(frames)}, XR frames ${xrFrames}; state: ${JSON.stringify(current).slice(0, 600)}`);
    }
    await sleep(100);
  }
}

const saved = (page) => waitFor(page, (s) => s.status === 'saved' && s.unacknowledged === 0, 'every edit saved');

/** Signs in on the staff page, claims the demo job from the queue and opens it. */
async function signInAndOpen(page) {
  await page.goto(`${base}/index.html`);
  await page.fill('#token', staffToken);
  await page.click('#signin-form button[type=submit]');
  const claim = page.locator(`tr[data-job="${jobId}"] button.claim`);
  await claim.waitFor({ timeout: 30000 });
  await claim.click();
  await page.waitForURL(/calibrate\.html/);
  await page.waitForSelector('body[data-ready=true]', { state: 'attached', timeout: 120000 });
  return waitFor(page, (s) => s.has_state && s.status === 'saved', 'the session state');
}

/** The wasm CPU time per frame over the last frames (the client keeps 600), and the frame rate
 * seen meanwhile (SwiftShader's, not a headset's). Beside it, a control: a fixed JavaScript
 * workload timed on the same main thread every 37 ms. Its spread is the machine's (two cores
 * shared with SwiftShader's rasterizer threads), not the client's. */
async function frameCost(page, frames = 60) {
  await page.evaluate(() => {
    window.__control = [];
    const work = () => {
      let x = 0;
      for (let i = 0; i < 25000; i++) x += Math.sqrt(i + (x % 7));
      return x;
    };
    window.__controlTimer = setInterval(() => {
      const started = performance.now();
      window.__controlSink = work();
      window.__control.push(performance.now() - started);
    }, 37);
  });
  const tracing = await startThreadTimes(page);
  const before = await state(page);
  const started = Date.now();
  const frameCount = (s) => s.frames.total;
  await waitFor(page, (s) => frameCount(s) >= frameCount(before) + frames, 'frames for the benchmark', 180000);
  const after = await state(page);
  const animationFrames = await tracing.stop();
  const control = (await page.evaluate(() => {
    clearInterval(window.__controlTimer);
    return window.__control;
  })).sort((a, b) => a - b);
  const at = (q) => control[Math.round((control.length - 1) * q)];
  return {
    ...after.frames,
    frames_per_second: (frameCount(after) - frameCount(before)) / ((Date.now() - started) / 1000),
    control: { count: control.length, median_ms: at(0.5), p95_ms: at(0.95) },
    animation_frames: animationFrames,
  };
}

/** Chromium's own trace of the page's animation-frame callbacks (`FireAnimationFrame`), per
 * displayed frame: the wall time and the main thread's CPU time (`tdur`), which leaves out the
 * time the thread was preempted or waited (for SwiftShader's GPU process, say). It is all the
 * page's JavaScript and wasm in the frame: in XR also IWER's (the emulated runtime). */
async function startThreadTimes(page) {
  const cdp = await page.context().newCDPSession(page);
  const events = [];
  cdp.on('Tracing.dataCollected', ({ value }) => events.push(...value));
  const done = new Promise((resolve) => cdp.once('Tracing.tracingComplete', resolve));
  await cdp.send('Tracing.start', { categories: 'devtools.timeline', transferMode: 'ReportEvents' });
  return {
    async stop() {
      await cdp.send('Tracing.end');
      await done;
      await cdp.detach();
      const callbacks = events
        .filter((e) => e.name === 'FireAnimationFrame' && e.ph === 'X' && e.dur !== undefined && e.tdur !== undefined)
        .sort((a, b) => a.ts - b.ts);
      // IWER runs a short callback of its own just before the session's frame callback: the
      // callbacks that follow each other within 2 ms make one displayed frame.
      const frames = [];
      for (const e of callbacks) {
        const last = frames[frames.length - 1];
        if (last && e.ts <= last.end + 2000) {
          last.dur += e.dur;
          last.tdur += e.tdur;
          last.end = e.ts + e.dur;
        } else {
          frames.push({ dur: e.dur, tdur: e.tdur, end: e.ts + e.dur });
        }
      }
      const quantiles = (values) => {
        const sorted = values.slice().sort((a, b) => a - b);
        const at = (q) => (sorted.length ? sorted[Math.round((sorted.length - 1) * q)] / 1000 : null);
        return { median_ms: at(0.5), p95_ms: at(0.95) };
      };
      return {
        callbacks: callbacks.length,
        frames: frames.length,
        wall: quantiles(frames.map((f) => f.dur)),
        thread: quantiles(frames.map((f) => f.tdur)),
      };
    },
  };
}

async function desktop() {
  const { context, page } = await launch({ xr: false });
  const report = { steps: [] };
  const start = await signInAndOpen(page);
  mark('signed in, job open');
  report.mesh = start.mesh;
  report.initial = start.camera_from_lidar;
  const canvas = page.locator('#view');
  await canvas.focus();
  await page.screenshot({ path: join(out, 'desktop.png') });

  // Keyboard nudges: yaw and forward.
  for (const key of ['l', 'l', 'w']) await page.keyboard.press(key);
  report.after_keys = (await saved(page)).camera_from_lidar;

  // Right-drag turns the camera.
  await page.mouse.move(640, 400);
  await page.mouse.down({ button: 'right' });
  for (let i = 1; i <= 10; i++) await page.mouse.move(640 + 6 * i, 400 + 2 * i);
  await page.mouse.up({ button: 'right' });
  report.after_drag = (await saved(page)).camera_from_lidar;
  mark('keys and a drag saved');

  // Refine with the panel's button: the server's proposal appears in the panel; Accept makes it
  // the pose.
  await page.click('#buttons button[data-action=refine]');
  const proposed = await waitFor(page, (s) => s.proposal !== null, 'the refinement proposal', 120000);
  report.proposal = proposed.proposal;
  mark('refinement proposed');
  await page.waitForFunction(() => document.getElementById('proposal').textContent.startsWith('refinement'), null, { timeout: 30000 });
  report.proposal_text = await page.textContent('#proposal');
  // A refinement that declined to move can only be dismissed; its pose is the start.
  await page.click(`#buttons button[data-action=${proposed.proposal.refused ? 'reject' : 'accept'}]`);
  report.after_accept = (await saved(page)).camera_from_lidar;
  mark('proposal accepted');
  await canvas.focus();

  // Click the surface to pin an anchor; the view looks where the camera does, so the middle
  // band of the canvas is on the image. Try a few spots until one is on the mesh and in view.
  let anchored = null;
  const spots = [[640, 420], [560, 430], [720, 430], [640, 480], [500, 380], [780, 380], [640, 340]];
  for (const [x, y] of spots) {
    await page.mouse.click(x, y);
    const s = await state(page);
    if (s.anchors.length > 0) { anchored = { x, y }; break; }
  }
  if (!anchored) throw new Error('no click placed an anchor');
  report.anchor_click = anchored;
  const withAnchor = await saved(page);
  report.anchor = withAnchor.anchors[0];
  mark('XR anchor pinned');
  mark('anchor pinned');

  // Move on with the anchor: translate-drag (Shift + right), nudges; the solver keeps the pin.
  await page.keyboard.down('Shift');
  await page.mouse.move(640, 300);
  await page.mouse.down({ button: 'right' });
  for (let i = 1; i <= 8; i++) await page.mouse.move(640 + 5 * i, 300 - 3 * i);
  await page.mouse.up({ button: 'right' });
  await page.keyboard.up('Shift');
  for (const key of ['a', 'r', 'j', 'w']) await page.keyboard.press(key);
  const moved = await saved(page);
  report.residuals_after_moves = moved.residuals_px;
  mark('moves with the anchor');

  // Cut the WebSocket in the middle of a drag: the edits keep coming, are kept and resent.
  await page.mouse.move(600, 300);
  await page.mouse.down({ button: 'right' });
  for (let i = 1; i <= 6; i++) await page.mouse.move(600 + 4 * i, 300);
  await page.evaluate(() => window.xrcal.drop_connection());
  for (let i = 7; i <= 14; i++) { await page.mouse.move(600 + 4 * i, 300 + i); await sleep(30); }
  await page.mouse.up({ button: 'right' });
  const reconnected = await waitFor(page, (s) => s.connections >= 2 && s.status === 'saved' && s.unacknowledged === 0, 'the reconnect');
  report.connections = reconnected.connections;
  report.after_cut = reconnected.camera_from_lidar;
  mark('reconnected after the cut');

  // Undo the last step and redo it (the server answers both with its state).
  await page.keyboard.press('Control+z');
  const undone = await saved(page);
  await page.keyboard.press('Control+y');
  const redone = await saved(page);
  report.undo_changed_pose = JSON.stringify(undone.camera_from_lidar) !== JSON.stringify(reconnected.camera_from_lidar);
  report.redo_restored_pose = JSON.stringify(redone.camera_from_lidar) === JSON.stringify(reconnected.camera_from_lidar);
  mark('undo and redo');

  // A second device (here a second tab, with its own WebSocket) opens the job from the demo's
  // link: it resumes the session's state. It turns the camera while the first still numbers
  // after its own last edit, so the first's next edit meets seq_conflict and must be
  // renumbered, not lost.
  const other = await context.newPage();
  await other.goto(`${base}/calibrate.html?job=${jobId}#token=${staffToken}`);
  await other.waitForSelector('body[data-ready=true]', { state: 'attached', timeout: 120000 });
  const resumed = await waitFor(other, (s) => s.has_state && s.status === 'saved', 'the second device');
  report.second_device = { resumed: { camera_from_lidar: resumed.camera_from_lidar, anchors: resumed.anchors }, first: { camera_from_lidar: redone.camera_from_lidar, anchors: redone.anchors } };
  await other.locator('#view').focus();
  await other.keyboard.press('l');
  report.second_device.pose = (await saved(other)).camera_from_lidar;
  await other.close();
  await page.bringToFront();
  await canvas.focus();
  const connectionsBefore = (await state(page)).connections;
  await page.keyboard.press('k');
  const afterConflict = await waitFor(page, (s) => s.connections > connectionsBefore && s.status === 'saved' && s.unacknowledged === 0, 'the renumbered edit saved');
  report.second_device.first_after = afterConflict.camera_from_lidar;
  report.second_device.first_error = afterConflict.last_error;
  mark('second device');

  // The claim is lost (released through the API here, as a lease that ran out would be): the next
  // edit is refused (not_holder) and the connection closed; the client claims the job again when
  // it reconnects, and the edit is saved.
  const released = await fetch(`${base}/api/v1/jobs/${jobId}/release`, { method: 'POST', headers: { Authorization: `Bearer ${staffToken}` } });
  report.claim_lost = { release_status: released.status };
  const connectionsBeforeLoss = (await state(page)).connections;
  await page.keyboard.press('i');
  const reclaimed = await waitFor(page, (s) => s.connections > connectionsBeforeLoss && s.status === 'saved' && s.unacknowledged === 0, 'the edit saved after claiming again');
  report.claim_lost.pose = reclaimed.camera_from_lidar;
  report.claim_lost.error = reclaimed.last_error;
  mark('claim lost and taken again');

  await page.screenshot({ path: join(out, 'desktop-anchor.png') });
  report.frame_cost = await frameCost(page);
  mark('XR frame cost');
  mark('frame cost');

  // The frame cost while the pose changes every frame (a slow right-drag), then the classic
  // overlay (V): the image as a flat panel with the points projected into it.
  const draggingTrace = await startThreadTimes(page);
  await page.mouse.move(500, 500);
  await page.mouse.down({ button: 'right' });
  for (let i = 1; i <= 60; i++) { await page.mouse.move(500 + i, 500); await sleep(20); }
  await page.mouse.up({ button: 'right' });
  report.frame_cost_moving = { ...(await saved(page)).frames, animation_frames: await draggingTrace.stop() };
  mark('frame cost while dragging');
  const drawCallsBefore = (await state(page)).frames.draw_calls_per_view;
  await page.keyboard.press('v');
  await frameCost(page, 5);
  report.overlay_draw_calls = (await state(page)).frames.draw_calls_per_view - drawCallsBefore;
  report.overlay_checkbox = await page.isChecked('[data-layer=overlay]');
  mark('classic overlay');
  await page.screenshot({ path: join(out, 'desktop-overlay.png') });
  await page.keyboard.press('v');

  // Submit with the panel's button.
  const final = await saved(page);
  report.final = final.camera_from_lidar;
  report.final_residuals_px = final.residuals_px;
  await page.click('#buttons button[data-action=submit]');
  await page.waitForFunction(() => document.getElementById('error').textContent.startsWith('submitted'), null, { timeout: 30000 });
  report.submitted = true;
  mark('submitted');
  await context.close();
  return report;
}

/** A quaternion [x, y, z, w] turning −z onto the unit vector `d`. */
function aim(d) {
  const from = [0, 0, -1];
  const cross = [from[1] * d[2] - from[2] * d[1], from[2] * d[0] - from[0] * d[2], from[0] * d[1] - from[1] * d[0]];
  const w = 1 + (from[0] * d[0] + from[1] * d[1] + from[2] * d[2]);
  const n = Math.hypot(cross[0], cross[1], cross[2], w);
  return [cross[0] / n, cross[1] / n, cross[2] / n, w / n];
}

async function xr() {
  const { context, page } = await launch({ xr: true });
  const report = {};
  const start = await signInAndOpen(page);
  mark('signed in, job open');
  report.initial = start.camera_from_lidar;
  await page.waitForSelector('#enter-vr:not([hidden])', { timeout: 30000 });
  await page.click('#enter-vr');
  const inXr = await waitFor(page, (s) => s.in_xr && s.xr && s.xr.frames > 20, 'XR frames', 60000);
  report.views_per_frame = inXr.xr.views_last_frame;
  mark('in XR');
  await page.screenshot({ path: join(out, 'xr-both-eyes.png') });

  const device = (f) => page.evaluate(f);
  const setRight = (p, q = [0, 0, 0, 1]) => page.evaluate(([p, q]) => {
    const c = window.__xrDevice.controllers.right;
    c.position.set(p[0], p[1], p[2]);
    c.quaternion.set(q[0], q[1], q[2], q[3]);
  }, [p, q]);
  const button = (name, value) => page.evaluate(([name, value]) => window.__xrDevice.controllers.right.updateButtonValue(name, value), [name, value]);
  const frames = async (n) => {
    const s0 = await state(page);
    await waitFor(page, (s) => s.xr.frames >= s0.xr.frames + n, `${n} XR frames`);
  };

  // Grab the camera with the right grip and move the hand 10 cm to the right (floor +x).
  const grip = [0.2, 1.3, -0.4];
  await setRight(grip);
  await frames(3);
  const beforeGrab = await state(page);
  await button('squeeze', 1);
  await frames(3);
  for (let i = 1; i <= 10; i++) { await setRight([grip[0] + 0.01 * i, grip[1], grip[2]]); await frames(1); }
  await button('squeeze', 0);
  await frames(3);
  const afterGrab = await saved(page);
  report.grab = { before: beforeGrab.camera_from_lidar, after: afterGrab.camera_from_lidar, hand_moved_floor_m: [0.1, 0, 0] };
  report.floor_from_lidar = afterGrab.xr.floor_from_lidar;
  mark('grab');

  // Precision mode (A), the same hand motion: a tenth of it.
  await button('a-button', 1); await frames(2); await button('a-button', 0); await frames(2);
  const precisionOn = await state(page);
  report.precision_on = precisionOn.precision;
  await setRight(grip); await frames(2);
  await button('squeeze', 1); await frames(3);
  for (let i = 1; i <= 10; i++) { await setRight([grip[0] + 0.01 * i, grip[1], grip[2]]); await frames(1); }
  await button('squeeze', 0); await frames(3);
  const afterPrecise = await saved(page);
  report.precise_grab = { before: afterGrab.camera_from_lidar, after: afterPrecise.camera_from_lidar, hand_moved_floor_m: [0.1, 0, 0] };
  mark('precise grab');
  await button('a-button', 1); await frames(2); await button('a-button', 0); await frames(2);

  // The right thumbstick pushed right turns the camera about its own vertical axis.
  const stickAxes = (hand, x, y) => page.evaluate(([hand, x, y]) => window.__xrDevice.controllers[hand].updateAxes('thumbstick', x, y), [hand, x, y]);
  const beforeStick = await saved(page);
  await stickAxes('right', 0.8, 0); await frames(8); await stickAxes('right', 0, 0); await frames(2);
  report.stick = { before: beforeStick.camera_from_lidar, after: (await saved(page)).camera_from_lidar };
  mark('thumbstick');

  // The trigger on the surface ahead (slightly down, where the camera looks) pins an anchor.
  let anchored = false;
  for (const dir of [[0, -0.25, -1], [0.1, -0.3, -1], [-0.1, -0.2, -1], [0, -0.4, -1], [0, -0.1, -1]]) {
    const n = Math.hypot(...dir);
    await setRight(grip, aim(dir.map((v) => v / n)));
    await frames(2);
    await button('trigger', 1); await frames(2); await button('trigger', 0); await frames(2);
    if ((await state(page)).anchors.length > 0) { anchored = true; break; }
  }
  if (!anchored) throw new Error('the trigger placed no anchor');
  const withAnchor = await saved(page);
  report.anchor = withAnchor.anchors[0];

  // Point at the anchor, squeeze, and sweep the ray a little: the anchor slides on the surface
  // (its pixel stays, the camera follows).
  const m = withAnchor.xr.floor_from_lidar;
  const p = withAnchor.anchors[0].point_in_lidar;
  const anchorFloor = [0, 1, 2].map((r) => m[r] * p[0] + m[4 + r] * p[1] + m[8 + r] * p[2] + m[12 + r]);
  const aimAt = (target) => {
    const d = [0, 1, 2].map((i) => target[i] - grip[i]);
    const n = Math.hypot(...d);
    return aim(d.map((v) => v / n));
  };
  await setRight(grip, aimAt(anchorFloor)); await frames(2);
  await button('squeeze', 1); await frames(2);
  for (let i = 1; i <= 5; i++) {
    await setRight(grip, aimAt([anchorFloor[0] + 0.06 * i, anchorFloor[1], anchorFloor[2]]));
    await frames(1);
  }
  await button('squeeze', 0); await frames(2);
  const anchorMoved = await saved(page);
  report.anchor_after_move = anchorMoved.anchors[0];
  mark('XR anchor moved');

  // Keep moving the hand (and turning it) while the anchor holds; cut the WebSocket mid-drag.
  await setRight(grip); await frames(2);
  const draggingTrace = await startThreadTimes(page);
  await button('squeeze', 1); await frames(3);
  for (let i = 1; i <= 24; i++) {
    const angle = 0.01 * i;
    await setRight([grip[0] + 0.004 * i, grip[1] + 0.002 * i, grip[2] - 0.003 * i], [0, Math.sin(angle / 2), 0, Math.cos(angle / 2)]);
    if (i === 12) await page.evaluate(() => window.xrcal.drop_connection());
    await frames(1);
  }
  await button('squeeze', 0);
  const dragFrames = await draggingTrace.stop();
  await frames(3);
  const afterCut = await waitFor(page, (s) => s.connections >= 2 && s.status === 'saved' && s.unacknowledged === 0, 'the reconnect');
  report.connections = afterCut.connections;
  report.residuals_after_moves = afterCut.residuals_px;
  report.frame_cost_moving = { ...afterCut.frames, animation_frames: dragFrames };
  mark('XR cut and drag');
  report.frame_cost = await frameCost(page);
  await page.screenshot({ path: join(out, 'xr-anchor.png') });

  // The left thumbstick pushed forward scales the world up about the head (the panel stays).
  const scaleBefore = (await state(page)).xr.world_scale;
  await stickAxes('left', 0, -0.8); await frames(6); await stickAxes('left', 0, 0); await frames(2);
  report.stick_world_scale = { before: scaleBefore, after: (await state(page)).xr.world_scale };
  mark('world scale');

  // Submit by pointing the right controller at the panel's Submit button and pulling the trigger.
  const target = afterCut.xr.buttons.find((b) => b.action === 'submit');
  if (!target) throw new Error('no submit button on the panel');
  const from = [0.1, 1.3, -0.2];
  const d = [0, 1, 2].map((i) => target.centre_floor_m[i] - from[i]);
  const n = Math.hypot(...d);
  await setRight(from, aim(d.map((v) => v / n)));
  await frames(3);
  await button('trigger', 1); await frames(2); await button('trigger', 0);
  await page.waitForFunction(() => document.getElementById('error').textContent.startsWith('submitted'), null, { timeout: 30000 });
  report.final = (await state(page)).camera_from_lidar;
  report.submitted = true;
  await context.close();
  return report;
}

async function selftest() {
  const { context, page } = await launch({ xr: false });
  await page.goto(`${base}/index.html`);
  const result = await page.evaluate(async () => {
    const module = await import('/pkg/xrcal_client.js');
    await module.default();
    const canvas = document.createElement('canvas');
    canvas.id = 'selftest';
    document.body.prepend(canvas);
    return module.self_test(canvas);
  });
  await page.locator('#selftest').screenshot({ path: join(out, 'selftest.png') });
  await context.close();
  return JSON.parse(result);
}

const scenarios = { desktop, xr, selftest };
try {
  if (!scenarios[scenario]) throw new Error(`no scenario ${scenario}; one of ${Object.keys(scenarios)}`);
  const report = await scenarios[scenario]();
  mark('done');
  report.timeline = timeline;
  writeFileSync(join(out, `${scenario}.json`), JSON.stringify(report, null, 1));
  log('done');
} catch (error) {
  log('FAILED:', error.stack || error.message);
  process.exit(1);
}
