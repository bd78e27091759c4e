// The sign-in and queue page's script (a file, so the Content-Security-Policy allows no inline script).
import init, { client_version } from './pkg/xrcal_client.js';
init().then(() => { document.getElementById('version').textContent = client_version(); });

const store = window.sessionStorage;
const $ = (id) => document.getElementById(id);

async function api(path, options = {}) {
  const response = await fetch('/api/v1' + path, {
    ...options,
    headers: { Authorization: 'Bearer ' + store.getItem('xrcal_token'), ...(options.headers || {}) },
  });
  const body = await response.json().catch(() => null);
  if (!response.ok) {
    const error = body && body.error ? `${body.error.code}: ${body.error.message}` : `HTTP ${response.status}`;
    throw new Error(error);
  }
  return body;
}

function cell(text, className) {
  const td = document.createElement('td');
  td.textContent = text;
  if (className) td.className = className;
  return td;
}

async function claimAndOpen(jobId) {
  try {
    await api(`/jobs/${jobId}/claim`, { method: 'POST' });
    window.location.href = `calibrate.html?job=${encodeURIComponent(jobId)}`;
  } catch (error) {
    $('queue-error').textContent = error.message;
  }
}

async function showQueue() {
  $('queue-error').textContent = '';
  const statuses = $('filter').value.split(',');
  try {
    const lists = await Promise.all(statuses.map((status) =>
      api('/jobs' + (status ? `?status=${status}&limit=100` : '?limit=100'))));
    const jobs = lists.flatMap((list) => list.jobs)
      .sort((a, b) => String(b.updated_at).localeCompare(String(a.updated_at)));
    const rows = jobs.map((job) => {
      const tr = document.createElement('tr');
      tr.dataset.job = job.job_id;
      tr.append(cell(job.job_id), cell(job.vehicle_id), cell(job.camera),
        cell(job.status, 'status-' + job.status),
        cell(new Date(job.updated_at).toLocaleString()));
      const action = document.createElement('td');
      if (job.status === 'ready' || job.status === 'claimed') {
        const button = document.createElement('button');
        button.textContent = job.status === 'ready' ? 'Claim and calibrate' : 'Open';
        button.className = 'claim';
        button.addEventListener('click', () => claimAndOpen(job.job_id));
        action.append(button);
      }
      tr.append(action);
      return tr;
    });
    $('jobs').replaceChildren(...rows);
    if (!rows.length) $('queue-error').textContent = 'No jobs with this status.';
  } catch (error) {
    $('queue-error').textContent = error.message;
  }
}

async function signIn(token) {
  store.setItem('xrcal_token', token);
  try {
    await api('/jobs?limit=1');
    $('signin').hidden = true;
    $('queue').hidden = false;
    await showQueue();
  } catch (error) {
    store.removeItem('xrcal_token');
    $('signin-error').textContent = 'Sign-in failed: ' + error.message;
  }
}

$('signin-form').addEventListener('submit', (event) => {
  event.preventDefault();
  signIn($('token').value.trim());
});
$('filter').addEventListener('change', showQueue);
$('refresh').addEventListener('click', showQueue);
$('signout').addEventListener('click', () => { store.removeItem('xrcal_token'); location.reload(); });

const fromLink = new URLSearchParams(location.hash.slice(1)).get('token');
if (fromLink) history.replaceState(null, '', location.pathname + location.search);
const token = fromLink || store.getItem('xrcal_token');
if (token) signIn(token);
