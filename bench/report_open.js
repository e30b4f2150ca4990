// The time a report page takes to open in headless Chromium: navigation
// start to the load event, as the page's own Performance timeline measures it
// (the browser's start-up excluded), best of REPEATS loads.
// Usage: node bench/report_open.js REPORT.html [REPEATS]
// Needs puppeteer-core in tests/.node (scripts/install-test-deps.sh) and
// /usr/bin/chromium (or LOOPID_CHROMIUM).
'use strict';
const path = require('path');
const puppeteer = require(path.join(__dirname, '..', 'tests', '.node', 'node_modules', 'puppeteer-core'));

(async () => {
  const file = path.resolve(process.argv[2]);
  const repeats = Number(process.argv[3] || 3);
  const browser = await puppeteer.launch({executablePath: process.env.LOOPID_CHROMIUM || '/usr/bin/chromium',
                                          args: ['--no-sandbox', '--disable-gpu'], headless: true});
  let best = Infinity;
  for (let i = 0; i < repeats; ++i) {
    const page = await browser.newPage();
    await page.goto('file://' + file, {waitUntil: 'load'});
    const ms = await page.evaluate(() => {
      const nav = performance.getEntriesByType('navigation')[0];
      return nav.loadEventEnd - nav.startTime;
    });
    best = Math.min(best, ms);
    await page.close();
  }
  await browser.close();
  console.log('load_ms=' + best.toFixed(1));
})().catch((e) => { console.error(e); process.exit(1); });
