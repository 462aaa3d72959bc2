-- wrk script of bench/run: every request POSTs the PNG at $BENCH_FRAME to the URL given to wrk;
-- at the end one line "BENCH_JSON {...}" with the latency distribution (microseconds), the
-- request count, the duration and the errors (wrk counts non-2xx answers as status errors).
local path = os.getenv("BENCH_FRAME")
local file = assert(io.open(path, "rb"), "cannot open BENCH_FRAME " .. tostring(path))
wrk.method = "POST"
wrk.body = file:read("*a")
file:close()
wrk.headers["Content-Type"] = "image/png"

function done(summary, latency, requests)
  local e = summary.errors
  io.write(string.format(
    'BENCH_JSON {"requests": %d, "duration_us": %d, "bytes": %d, "min_us": %d, "max_us": %d, ' ..
    '"mean_us": %.1f, "p50_us": %d, "p90_us": %d, "p99_us": %d, "errors": {"connect": %d, ' ..
    '"read": %d, "write": %d, "status": %d, "timeout": %d}}\n',
    summary.requests, summary.duration, summary.bytes, latency.min, latency.max, latency.mean,
    latency:percentile(50), latency:percentile(90), latency:percentile(99),
    e.connect, e.read, e.write, e.status, e.timeout))
end
