// Loads report pages in headless Chromium (puppeteer-core, installed by
// scripts/install-test-deps.sh into tests/.node) and checks each one:
//  - no console error, no page error, no dialog (a user string run as script)
//    and no network request but the page itself;
//  - every chart (svg.chart) draws data: each series holds points and its
//    path has at least two points (or markers);
//  - every number printed from the result (span.num, data-path a JSON
//    pointer into the result JSON) equals the JSON value at the printed
//    precision (half a unit of the last digit);
//  - the expected sections are there; a full-page screenshot is written.
// Usage: node check_report.js CASES.json OUT_DIR
// CASES.json: [{"name", "url" (the report), "result" (result JSON file or null),
//               "min_charts", "text": [strings the page must show as text]}]
// Prints one line per case and exits 1 on any failure.
'use strict';
const fs = require('fs');
const path = require('path');
const puppeteer = require(path.join(__dirname, '..', '.node', 'node_modules', 'puppeteer-core'));

function pointer(doc, p) {
  let node = doc;
  for (const raw of p.split('/').slice(1)) {
    const key = raw.replace(/~1/g, '/').replace(/~0/g, '~');
    if (node === null || typeof node !== 'object' || !(key in node)) return undefined;
    node = node[key];
  }
  return node;
}

async function check(browser, c, outDir) {
  const problems = [];
  const page = await browser.newPage();
  await page.setViewport({width: 1100, height: 900});
  const requests = [];
  page.on('console', (m) => { if (m.type() === 'error') problems.push('console error: ' + m.text()); });
  page.on('pageerror', (e) => problems.push('page error: ' + e.message));
  page.on('dialog', async (d) => { problems.push('dialog opened: ' + d.message()); await d.dismiss(); });
  page.on('request', (r) => requests.push(r.url()));
  const response = await page.goto(c.url, {waitUntil: 'load', timeout: 60000});
  if (!response || response.status() !== 200) problems.push('status ' + (response && response.status()));
  const csp = response ? response.headers()['content-security-policy'] || '' : '';
  if (!csp.includes("default-src 'none'")) problems.push('no strict Content-Security-Policy: ' + csp);
  const others = requests.filter((u) => u !== c.url);
  if (others.length) problems.push('network requests: ' + others.join(', '));
  const facts = await page.evaluate(() => {
    const charts = [...document.querySelectorAll('svg.chart')].map((svg) => {
      const series = [...svg.querySelectorAll('g.series')].map((g) => {
        const d = (g.querySelector('path') || {getAttribute: () => ''}).getAttribute('d') || '';
        const marks = g.querySelectorAll('circle, path').length;
        return {points: Number(g.dataset.points), path_points: (d.match(/[ML]/g) || []).length, marks};
      });
      const box = svg.getBoundingClientRect();
      return {title: svg.getAttribute('aria-label'), series, width: box.width, height: box.height};
    });
    const numbers = [...document.querySelectorAll('span.num')].map((s) => ({
      path: s.dataset.path, digits: Number(s.dataset.digits), format: s.dataset.format, text: s.textContent}));
    const sections = [...document.querySelectorAll('section')].map((s) => s.id);
    return {charts, numbers, sections, text: document.body.innerText, scripts: document.scripts.length};
  });
  if (facts.scripts !== 0) problems.push(facts.scripts + ' script elements');
  if (facts.charts.length < c.min_charts) problems.push(facts.charts.length + ' charts, expected >= ' + c.min_charts);
  for (const ch of facts.charts) {
    if (!ch.series.length) problems.push('chart without data: ' + ch.title);
    if (!(ch.width > 100 && ch.height > 50)) problems.push('chart not laid out: ' + ch.title);
    for (const s of ch.series)
      if (!(s.points > 0 && (s.path_points >= 2 || s.marks > 0))) problems.push('empty series in ' + ch.title);
  }
  let compared = 0;
  if (c.result) {
    const result = JSON.parse(fs.readFileSync(c.result, 'utf8'));
    for (const n of facts.numbers) {
      const v = pointer(result, n.path);
      const p = Number(n.text);
      if (typeof v !== 'number') { problems.push(n.path + ' is not a number in the JSON'); continue; }
      const tol = n.format === 'fixed' ? 0.5 * Math.pow(10, -n.digits) : 0.5 * Math.pow(10, 1 - n.digits) * Math.abs(v);
      if (!(Math.abs(p - v) <= tol * (1 + 1e-9) + 1e-300)) problems.push(n.path + ': page ' + n.text + ', JSON ' + v);
      ++compared;
    }
    if (compared < 3) problems.push('only ' + compared + ' numbers compared');
    for (const id of c.sections || [])
      if (!facts.sections.includes(id)) problems.push('no section ' + id);
  }
  for (const t of c.text || []) if (!facts.text.includes(t)) problems.push('text not shown: ' + t);
  const shot = path.join(outDir, c.name + '.png');
  await page.screenshot({path: shot, fullPage: true});
  await page.screenshot({path: path.join(outDir, c.name + '-top.png')});  // the first screen (docs/report.md)
  await page.close();
  console.log((problems.length ? 'FAIL ' : 'ok   ') + c.name + ': ' + facts.charts.length + ' charts, ' + compared +
              ' numbers equal to the JSON, screenshot ' + shot);
  for (const p of problems) console.log('     ' + p);
  return problems.length === 0;
}

(async () => {
  const cases = JSON.parse(fs.readFileSync(process.argv[2], 'utf8'));
  const outDir = process.argv[3];
  fs.mkdirSync(outDir, {recursive: true});
  const browser = await puppeteer.launch({
    executablePath: process.env.LOOPID_CHROMIUM || '/usr/bin/chromium',
    args: ['--no-sandbox', '--disable-gpu', '--disable-dev-shm-usage'],
    headless: true,
  });
  let ok = true;
  try {
    for (const c of cases) ok = (await check(browser, c, outDir)) && ok;
  } finally {
    await browser.close();
  }
  if (!cases.length) ok = false;
  process.exit(ok ? 0 : 1);
})().catch((e) => { console.error(e); process.exit(1); });
