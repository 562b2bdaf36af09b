// A TCP proxy for the browser tests: forwards every connection to the server and can drop
// them all at once (what a lost link or a restarting server does to a WebSocket).
import net from 'node:net';

export function startProxy(target, port = 0) {
  const sockets = new Set();
  const server = net.createServer((client) => {
    const upstream = net.connect(Number(target.port), target.hostname);
    const pair = { client, upstream };
    sockets.add(pair);
    client.pipe(upstream);
    upstream.pipe(client);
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
        close() { this.dropAll(); server.close(); },
      });
    });
  });
}
