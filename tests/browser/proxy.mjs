// A TCP proxy for the browser tests: forwards every connection to the server, can drop
// them all at once (what a lost link or a restarting server does to a WebSocket), and can
// narrow either direction to a rate (a slow cellular or satellite link in front of the page).
//
//   page --tcp--> [proxy] --(uplink: token bucket)--> server
//   page <--tcp-- [proxy] <--(downlink: token bucket)-- server
//
// A narrowed direction holds at most HOLD bytes in the proxy and stops reading beyond that,
// so the rest waits in the kernel's socket buffers in front of it (TCP never drops): where
// a bottleneck's deep buffer keeps it on a real path, after the sender's socket took it.
import net from 'node:net';

const BURST = 1500; // bytes the bucket lets through at once
const HOLD = 2048; // bytes a narrowed direction holds in the proxy before it stops reading

// Forwards `src` to `dst` at `rate()` bytes per second (0: as fast as it comes).
function shape(src, dst, rate, count) {
  const queue = [];
  let held = 0;
  let tokens = BURST;
  let last = Date.now();
  let timer = null;
  function pump() {
    timer = null;
    while (queue.length) {
      const r = rate();
      const now = Date.now();
      if (!r) {
        tokens = BURST;
      } else {
        tokens = Math.min(BURST, tokens + ((now - last) / 1000) * r);
      }
      last = now;
      if (dst.writableLength > HOLD * 8) {
        // The receiving side is slow itself: wait for it (as a pipe would).
        dst.once('drain', () => { if (!timer) pump(); });
        return;
      }
      const chunk = queue[0];
      const n = r ? Math.min(chunk.length, Math.max(0, Math.floor(tokens))) : chunk.length;
      if (n === 0) {
        timer = setTimeout(pump, Math.max(1, Math.ceil(((1 - tokens) / r) * 1000)));
        return;
      }
      dst.write(chunk.subarray(0, n));
      count(n);
      tokens -= n;
      held -= n;
      if (n === chunk.length) queue.shift(); else queue[0] = chunk.subarray(n);
      if (held <= HOLD / 2 && src.isPaused()) src.resume();
    }
  }
  src.on('data', (chunk) => {
    queue.push(chunk);
    held += chunk.length;
    if (held > HOLD) src.pause();
    if (!timer) pump();
  });
}

export function startProxy(target, port = 0) {
  const sockets = new Set();
  const rates = { up: 0, down: 0 };
  const bytes = { up: 0, down: 0 };
  const server = net.createServer((client) => {
    const upstream = net.connect(Number(target.port), target.hostname);
    client.setNoDelay(true);
    upstream.setNoDelay(true);
    const pair = { client, upstream };
    sockets.add(pair);
    shape(client, upstream, () => rates.up, (n) => { bytes.up += n; });
    shape(upstream, client, () => rates.down, (n) => { bytes.down += n; });
    const end = () => { sockets.delete(pair); client.destroy(); upstream.destroy(); };
    client.on('error', end); upstream.on('error', end);
    client.on('close', end); upstream.on('close', end);
  });
  return new Promise((resolve) => {
    server.listen(port, '127.0.0.1', () => {
      resolve({
        port: server.address().port,
        // Destroys every open connection; returns how many there were.
        dropAll() {
          const n = sockets.size;
          for (const { client, upstream } of [...sockets]) { client.destroy(); upstream.destroy(); }
          sockets.clear();
          return n;
        },
        // Narrows the uplink (page to server) and the downlink to these bytes per second
        // (0: no limit), for open and new connections alike.
        setRates({ up = 0, down = 0 }) { rates.up = up; rates.down = down; },
        // Bytes forwarded so far each way (all connections).
        bytes() { return { ...bytes }; },
        close() { this.dropAll(); server.close(); },
      });
    });
  });
}
