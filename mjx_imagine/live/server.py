"""The live page's server: one port, plain HTTP for the page and a websocket (/ws) for its data,
on an asyncio loop in a thread of its own, so that the planner never waits for a browser.

    server = Server("127.0.0.1", 8080, on_message)   # binds now: a port in use raises InputError
    server.publish(text)                             # from any thread: returns at once
    server.close()

Every message published is kept, in order, and every browser is sent all of them from the first,
each at its own pace: a browser that connects late sees the whole run, one that is slow falls
behind alone, and one that closes is forgotten. A browser's own messages go to on_message(dict)
on the server's thread; on_clients(n) hears how many browsers are connected whenever that changes.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import socket
import threading

from websockets.asyncio.server import serve
from websockets.datastructures import Headers
from websockets.exceptions import ConnectionClosed
from websockets.http11 import Response

from mjx_imagine.errors import InputError

CLOSE_SECONDS = 1.0  # at the end, how long browsers may take to receive what is left
MAX_INCOMING = 4096  # bytes: a browser sends only small commands (pause, step)


def bind(host: str, port: int) -> socket.socket:
    """A listening socket on host:port; raises InputError (a port in use, a host not of this
    machine) before anything else happens."""
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    except socket.gaierror as e:
        raise InputError(f"--host {host}: not an address of this machine ({e.strerror})") from None
    family, kind, proto, _, address = infos[0]
    sock = socket.socket(family, kind, proto)
    try:
        sock.bind(address)
        sock.listen()
    except OSError as e:
        sock.close()
        what = "is in use" if e.errno in (98, 48) else f"cannot be served ({e.strerror or e})"
        raise InputError(f"--port {port}: {host}:{port} {what}; give another --port (0: any free "
                         f"one)") from None
    return sock


class Server:
    def __init__(self, host: str, port: int, page: bytes, on_message=None, on_clients=None):
        self.sock = bind(host, port)
        self.host, self.port = host, self.sock.getsockname()[1]
        self.page = page
        self.on_message, self.on_clients = on_message, on_clients
        self.history: list[str] = []
        self._generation = 0  # reset() bumps it: each browser then starts from the new first message
        self.clients = 0
        self._lock = threading.Lock()
        self._loop = asyncio.new_event_loop()
        self._ready = threading.Event()
        self._stop = None  # an asyncio.Event, made on the loop
        self._new = None  # set when a message arrives; replaced after each
        self._thread = threading.Thread(target=self._run, name="live-server", daemon=True)
        self._thread.start()
        self._ready.wait()

    @property
    def address(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}"

    def publish(self, text: str) -> None:
        """Keeps `text` (a JSON message) and wakes the browsers' senders; never blocks on them."""
        with self._lock:
            self.history.append(text)
        with contextlib.suppress(RuntimeError):  # the loop has ended: nobody is listening
            self._loop.call_soon_threadsafe(self._wake)

    def reset(self, text: str) -> None:
        """Forgets every message kept and starts again from `text` (a study's next run): every
        browser is sent it next, and what follows."""
        with self._lock:
            self.history = [text]
            self._generation += 1
        with contextlib.suppress(RuntimeError):
            self._loop.call_soon_threadsafe(self._wake)

    def close(self, wait: float = CLOSE_SECONDS) -> None:
        """Stops serving, after up to `wait` seconds for the browsers to receive what was published."""
        if not self._thread.is_alive():
            return
        self._loop.call_soon_threadsafe(self._finish, wait)
        self._thread.join(wait + 2.0)

    # -- the server's thread ---------------------------------------------------------------------

    def _run(self) -> None:
        asyncio.set_event_loop(self._loop)
        self._loop.run_until_complete(self._main())
        self._loop.close()

    async def _main(self) -> None:
        self._stop, self._new = asyncio.Event(), asyncio.Event()
        self._sent: dict = {}  # connection -> messages sent to it
        async with serve(self._client, sock=self.sock, process_request=self._http, compression=None,
                         max_size=MAX_INCOMING, ping_interval=None) as server:
            self._ready.set()
            await self._stop.wait()
            server.close()

    def _wake(self) -> None:
        new, self._new = self._new, asyncio.Event()
        new.set()

    def _finish(self, wait: float) -> None:
        async def drained():
            deadline = self._loop.time() + wait
            while self._loop.time() < deadline and any(
                    n < len(self.history) for n in self._sent.values()):
                await asyncio.sleep(0.02)
            self._stop.set()

        self._loop.create_task(drained())

    def _http(self, connection, request):
        """The page at / and the websocket at /ws, to this page alone: a browser sends the Origin
        of the page that opens a websocket, and one from another site (which could pause the
        planner from any tab) is refused; programs that send none are let in."""
        if request.path == "/ws":
            origin = request.headers.get("Origin")
            if origin is not None and origin != f"http://{request.headers.get('Host')}":
                return connection.respond(403, "another site's page may not connect\n")
            return None
        if request.path.split("?")[0] not in ("/", "/index.html"):
            return connection.respond(404, "not found\n")
        headers = Headers([("Content-Type", "text/html; charset=utf-8"),
                           ("Content-Length", str(len(self.page))), ("Cache-Control", "no-store"),
                           ("Connection", "close")])
        return Response(200, "OK", headers, self.page)

    def _count(self, change: int) -> None:
        self.clients += change
        if self.on_clients is not None:
            self.on_clients(self.clients)

    async def _client(self, ws) -> None:
        self._sent[ws], generation = 0, self._generation
        self._count(+1)
        listener = asyncio.create_task(self._listen(ws))
        try:
            while not self._stop.is_set():
                new = self._new
                with self._lock:
                    if generation != self._generation:
                        self._sent[ws], generation = 0, self._generation
                    todo = self.history[self._sent[ws]:]
                for text in todo:
                    await ws.send(text)
                    self._sent[ws] += 1
                if not todo:
                    waiter = asyncio.create_task(new.wait())
                    done, _ = await asyncio.wait([waiter, listener], return_when=asyncio.FIRST_COMPLETED)
                    waiter.cancel()
                    if listener in done:  # the browser went away
                        break
        except ConnectionClosed:
            pass
        finally:
            listener.cancel()
            del self._sent[ws]
            self._count(-1)

    async def _listen(self, ws) -> None:
        with contextlib.suppress(ConnectionClosed):
            async for text in ws:
                try:
                    message = json.loads(text)
                except ValueError:
                    continue
                if isinstance(message, dict) and self.on_message is not None:
                    self.on_message(message)
