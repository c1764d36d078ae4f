// The dashboard page's timing probe, evaluated in the page by the browser test
// (tests/apps/test_dashboard.py) and the benchmark (bench/bench_dashboard_render.py): at each
// change of the status block's data-stamp (the Unix time of the simulator state shown, sent
// in the same viser message window as the robot's pose) it records [Date.now() ms, stamp s]
// in window.__rsds.
() => {
  window.__rsds = [];
  let last = null;
  new MutationObserver(() => {
    const el = document.getElementById('rsds-status');
    const stamp = el && el.dataset.stamp;
    if (stamp && stamp !== last) { last = stamp; window.__rsds.push([Date.now(), +stamp]); }
  }).observe(document.body, {subtree: true, childList: true, attributes: true,
                             characterData: true});
}
