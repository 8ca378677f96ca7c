// The operator console's page logic: the state and the alert log arrive as Server-Sent Events (/api/events), the
// view as MJPEG (/stream.mjpg), the timeline by polling /api/timeline. No library, nothing from the network but
// this server: the page works offline at a dock.
'use strict';

// The token the page was opened with (?token=T) goes on every request: EventSource and <img> cannot set headers.
const token = new URLSearchParams(location.search).get('token');
function withToken(path, params) {
  const q = new URLSearchParams(params || {});
  if (token) q.set('token', token);
  const s = q.toString();
  return s ? path + '?' + s : path;
}
const $ = (id) => document.getElementById(id);
const STATE_TEXT = { safe: 'ON TARGET', deviating: 'DEVIATING', target_lost: 'TARGET LOST' };

let alerts = [];         // the alert log, newest last (the server's rows)
let timeline = [];       // [frame, time, deviating, active, fired, rule]
let timelineNext = 0;
const firstSeen = {};     // alert id -> Date.now() when this page first showed it (the browser test reads it)

function showState(s) {
  const state = s.state || 'unknown';
  if (document.body.dataset.state !== state) document.body.dataset.stateSince = Date.now();
  document.body.dataset.state = state;
  $('state').className = 'state-' + state;
  $('state').textContent = STATE_TEXT[state] || 'WAITING';
  $('reason').textContent = s.reason || '';
  $('ratio').textContent = s.d_over_l == null ? '–' : s.d_over_l.toFixed(2);
  $('stage').textContent = s.stage || 'unknown (no truth file)';
  $('frame').textContent = s.frame + ' at ' + s.time.toFixed(2) + ' s' + (s.alert_active ? '  (alert active)' : '');
  $('latency').textContent = s.latency_ms.toFixed(1) + ' ms (mean ' + s.latency_mean_ms.toFixed(1) + ' ms)';
  $('counters').textContent = s.processed + ' processed, ' + s.dropped + ' dropped by the source (of ' + s.captured +
    ' captured), ' + s.view_skipped + ' skipped by this view';
  $('source').textContent = s.source;
}

function statusCell(map) {
  const td = document.createElement('td');
  for (const [sink, st] of Object.entries(map || {})) {
    const span = document.createElement('div');
    span.className = st.split(':')[0];
    span.textContent = sink + ': ' + st;
    td.appendChild(span);
  }
  if (!td.childNodes.length) td.textContent = 'no sinks';
  return td;
}

function cell(text) {
  const td = document.createElement('td');
  td.textContent = text;
  return td;
}

// The alert to acknowledge: the newest deviation alert, unless it is acknowledged already.
function activeAlert() {
  for (let i = alerts.length - 1; i >= 0; --i)
    if (alerts[i].type === 'deviation_alert') return alerts[i].acked ? null : alerts[i];
  return null;
}

function showAlerts(rows) {
  alerts = rows;
  const body = document.querySelector('#alerts tbody');
  body.textContent = '';
  for (const a of rows.slice().reverse()) {
    const tr = document.createElement('tr');
    tr.className = 'alert-row ' + a.type;
    tr.dataset.id = a.id;
    tr.dataset.acked = a.acked ? 'yes' : 'no';
    tr.dataset.seenMs = firstSeen[a.id] = firstSeen[a.id] || Date.now();
    tr.append(cell(a.wall_time), cell(a.type === 'deviation_alert' ? 'DEVIATION ALERT' : 'alert cleared'),
              cell(a.frame), cell(a.reason), statusCell(a.delivery));
    const ack = a.acked ? statusCell(a.ack_delivery) : cell(a.type === 'deviation_alert' ? 'not yet' : '');
    if (a.acked) ack.prepend(Object.assign(document.createElement('div'), { textContent: 'at ' + a.ack_time }));
    tr.appendChild(ack);
    body.appendChild(tr);
  }
  const act = activeAlert();
  $('ack').disabled = !act;
  $('ack').dataset.alertId = act ? act.id : '';
  const last = rows.filter((a) => a.type === 'deviation_alert').pop();
  if (act) $('ack-status').textContent = 'Alert ' + act.id + ' at ' + act.wall_time + ': take over, then confirm.';
  else if (last) $('ack-status').textContent = 'You have control: alert ' + last.id + ' acknowledged at ' + last.ack_time + '.';
  drawTimeline();
}

async function acknowledge() {
  const id = $('ack').dataset.alertId;
  if (!id) return;
  $('ack').disabled = true;
  try {
    const r = await fetch(withToken('api/ack'), {
      method: 'POST', headers: { 'Content-Type': 'application/json' }, body: JSON.stringify({ alert_id: id }),
    });
    const j = await r.json();
    if (!r.ok) throw new Error(j.error || r.statusText);
    $('ack-status').textContent = 'Acknowledged: ' + id + ' (sent as ' + (j.ack_id || 'a local acknowledgement') + ').';
  } catch (e) {
    $('ack-status').textContent = 'The acknowledgement failed: ' + e.message;
    $('ack').disabled = false;
  }
}

const COLORS = { safe: '#43a047', deviating: '#e53935', target_lost: '#7f0000', nothing: '#ef9a9a' };
function entryColor(e) {
  if (e[5] === 'target_lost') return COLORS.target_lost;
  if (!e[2]) return COLORS.safe;
  return e[5] === 'nothing' ? COLORS.nothing : COLORS.deviating;  // deviating: nothing recognised, or off target
}

// Like aerolite-warn-eval's timelines: the decision band over the landing's time, the alerts as red triangles.
function drawTimeline() {
  const c = $('timeline'), g = c.getContext('2d');
  g.clearRect(0, 0, c.width, c.height);
  if (!timeline.length) return;
  const t0 = timeline[0][1], t1 = Math.max(timeline[timeline.length - 1][1], t0 + 1);
  const x = (t) => 40 + (c.width - 60) * (t - t0) / (t1 - t0);
  for (let i = 0; i < timeline.length; ++i) {
    const e = timeline[i], next = i + 1 < timeline.length ? timeline[i + 1][1] : e[1] + 0.1;
    g.fillStyle = entryColor(e);
    g.fillRect(Math.floor(x(e[1])), 30, Math.max(1, Math.ceil(x(next) - x(e[1]))), 40);
    if (e[4]) {
      g.fillStyle = '#ff1744';
      g.beginPath(); g.moveTo(x(e[1]), 28); g.lineTo(x(e[1]) - 7, 12); g.lineTo(x(e[1]) + 7, 12); g.fill();
    }
  }
  g.fillStyle = '#bbb'; g.font = '12px sans-serif';
  g.fillText(t0.toFixed(1) + ' s', 40, 90);
  g.fillText(t1.toFixed(1) + ' s', c.width - 60, 90);
  g.fillText('decision', 0, 55);
}

async function pollTimeline() {
  try {
    const r = await fetch(withToken('api/timeline', { since: timelineNext }));
    if (r.ok) {
      const j = await r.json();
      if (j.from > timelineNext) timeline = [];  // the server dropped old entries: start over from what it has
      timeline = timeline.concat(j.entries);
      timelineNext = j.next;
      drawTimeline();
    }
  } catch (e) { /* the link state shows it; the next poll retries */ }
  setTimeout(pollTimeline, 1000);
}

function connect() {
  const es = new EventSource(withToken('api/events'));
  es.onopen = () => { $('link').textContent = 'live'; $('link').className = 'link-up'; };
  es.onerror = () => { $('link').textContent = 'connection lost, retrying…'; $('link').className = 'link-down'; };
  es.addEventListener('state', (ev) => showState(JSON.parse(ev.data)));
  es.addEventListener('alerts', (ev) => showAlerts(JSON.parse(ev.data)));
}

$('view').src = withToken('stream.mjpg');
$('ack').addEventListener('click', acknowledge);
connect();
pollTimeline();
