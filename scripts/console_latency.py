#!/usr/bin/env python3
"""Console key-to-screen latency and idle CPU, in a pty (stdlib only).

Usage: scripts/console_latency.py target/release/radloc replay missions/fig5-three-sources.toml --no-log --speed 0

Waits for the survey to be done (DONE), measures the process CPU over 10 s idle, then
presses x (list/hide rejected candidates) 20 times and times each until the change is
on the terminal."""
import os, pty, sys, time, select, fcntl, termios, struct, statistics
args = sys.argv[1:]
pid, fd = pty.fork()
if pid == 0:
    os.environ["TERM"] = "xterm-256color"
    os.execvp(args[0], args)
fcntl.ioctl(fd, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 80, 0, 0))
buf = b""
def read_until(needle, limit=30):
    global buf
    end = time.time() + limit
    while time.time() < end:
        r,_,_ = select.select([fd],[],[],0.01)
        if r:
            chunk = os.read(fd, 65536); buf += chunk
            if needle in buf: return True
    return False
assert read_until(b"DONE", 60)
time.sleep(1.0)
# idle CPU over 10 s
def cpu():
    f = open("/proc/%d/stat" % pid).read().split(")")[1].split()
    return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")
c0, t0 = cpu(), time.time()
end = time.time() + 10
while time.time() < end:
    r,_,_ = select.select([fd],[],[],0.1)
    if r: os.read(fd, 65536)
c1, t1 = cpu(), time.time()
print("idle CPU: %.2f %% of a core over %.0f s" % (100*(c1-c0)/(t1-t0), t1-t0))
lat = []
for i in range(20):
    buf = b""
    key = b"x"
    want = b"listed" if i % 2 == 0 else b"hidden"
    t = time.time(); os.write(fd, key)
    ok = read_until(want, 5)
    lat.append((time.time()-t)*1000 if ok else float('nan'))
    time.sleep(0.2)
print("key-to-screen latency: median %.1f ms, max %.1f ms over %d presses" % (statistics.median(lat), max(lat), len(lat)))
os.write(fd, b"q")
time.sleep(0.5)
os.close(fd)
os.waitpid(pid, 0)
