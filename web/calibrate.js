// The calibration page's script (a file, so the Content-Security-Policy allows no inline script).
import init, { start, xr_supported } from './pkg/xrcal_client.js';

const $ = (id) => document.getElementById(id);
const params = new URLSearchParams(location.search);
const jobId = params.get('job');
// A link may carry the token in the fragment (never sent to the server); keep it for this tab only.
const fromLink = new URLSearchParams(location.hash.slice(1)).get('token');
if (fromLink) {
  sessionStorage.setItem('xrcal_token', fromLink);
  history.replaceState(null, '', location.pathname + location.search);
}
const token = sessionStorage.getItem('xrcal_token');
$('job').textContent = jobId || '(none)';

const labels = { undo: 'Undo', redo: 'Redo', remove_anchor: 'Remove anchor', refine: 'Refine',
  accept: 'Accept', reject: 'Reject', precision: 'Precision 1:10', submit: 'Submit' };

function render(client) {
  const panel = JSON.parse(client.panel_json());
  const [x, y, z] = panel.position_m;
  const [roll, pitch, yaw] = panel.roll_pitch_yaw_deg;
  $('readout').textContent =
    `x ${x.toFixed(3)} m  y ${y.toFixed(3)} m  z ${z.toFixed(3)} m\n` +
    `roll ${roll.toFixed(2)}°  pitch ${pitch.toFixed(2)}°  yaw ${yaw.toFixed(2)}°\n` +
    `${panel.anchors.length} anchors, ${panel.dof_left} DoF left${panel.precision ? ', precision 1:10' : ''}`;
  $('anchors').textContent = panel.anchors
    .map((a) => `${a.id}: ${a.residual_px.toFixed(2)} px${a.outlier ? '  disagrees' : ''}`).join('\n');
  const p = panel.proposal;
  $('proposal').textContent = !p ? '' : p.refused ? `refinement refused: ${p.refused}` :
    `refinement: moves ${p.change_deg.toFixed(2)}° / ${p.change_m.toFixed(3)} m\n` +
    `± ${p.uncertainty_deg.toFixed(2)}° / ${p.uncertainty_m.toFixed(3)} m, cost ${p.cost_initial.toFixed(3)} → ${p.cost_final.toFixed(3)}`;
  const indicator = $('indicator');
  indicator.textContent = panel.status;
  indicator.className = panel.status.startsWith('saved') ? 'saved' : panel.status.startsWith('saving') ? 'saving' : 'offline';
  $('error').textContent = panel.error || '';
  const names = panel.buttons;
  if ($('buttons').dataset.names !== names.join(',')) {
    $('buttons').dataset.names = names.join(',');
    $('buttons').replaceChildren(...names.map((name) => {
      const button = document.createElement('button');
      button.textContent = labels[name] || name;
      button.dataset.action = name;
      if (name === 'submit') button.className = 'primary';
      button.addEventListener('click', () => client.act(name));
      return button;
    }));
  }
  const [stepDeg, stepM] = panel.step_deg_m;
  document.body.classList.toggle('in-xr', client.in_xr());
  for (const box of document.querySelectorAll('[data-layer]')) box.checked = panel.layers[box.dataset.layer];
  $('step').textContent = `${stepDeg}° / ${stepM * 100} cm`;
}

async function main() {
  if (!jobId || !token) {
    $('error').textContent = 'Open a job from the queue (index.html), or use the link xrcal serve --demo prints.';
    return;
  }
  await init();
  const canvas = $('view');
  let client;
  try {
    client = await start(canvas, location.origin, jobId, token);
  } catch (error) {
    $('error').textContent = String(error);
    return;
  }
  window.xrcal = client;
  for (const box of document.querySelectorAll('[data-layer]')) {
    box.addEventListener('change', () => client.set_layer(box.dataset.layer, box.checked));
  }
  canvas.focus();
  if (await xr_supported()) {
    $('enter-vr').hidden = false;
    $('enter-vr').addEventListener('click', () => client.enter_xr().catch((e) => { $('error').textContent = String(e); }));
  }
  render(client);
  setInterval(() => render(client), 100);
  document.body.dataset.ready = 'true';
}
main();
