// Run MicroPython code in the genuine MicroPython VM (npm WebAssembly port). Driven by tools/dev/mpvm.py.
//   node tools/dev/mpvm.mjs [--heapsize BYTES] [--path VMDIR=HOSTDIR]... < script.py
// - The script's stdout and stderr go to our stdout (one console, like the board's UART).
// - --path copies HOSTDIR's .py files (recursively, skipping __pycache__) to VMDIR and puts VMDIR on sys.path.
// - Code runs with runPythonAsync, so top-level `await` works. `asyncio.run(coro)` cannot block in this VM:
//   it is deferred and the coroutines are awaited, in order, once the script's top level has finished.
// - Exit 0: done. Exit 1: the script raised; our stderr ends with MARKER + " <Type>\n" + the traceback.
//   Exit 2: harness error (bad arguments, unreadable host dir). SystemExit(0 or None) counts as done.
import fs from "node:fs";
import path from "node:path";
import { loadMicroPython } from "@micropython/micropython-webassembly-pyscript";

const MARKER = "\x01MPVM-EXCEPTION";
let heapsize = 2 * 1024 * 1024;
const paths = [];
const argv = process.argv.slice(2);
for (let i = 0; i < argv.length; i++) {
  if (argv[i] === "--heapsize") heapsize = parseInt(argv[++i], 10);
  else if (argv[i] === "--path") {
    const spec = argv[++i] || "";
    const eq = spec.indexOf("=");
    if (eq <= 0) fail(`--path wants VMDIR=HOSTDIR, got ${JSON.stringify(spec)}`);
    paths.push([spec.slice(0, eq), spec.slice(eq + 1)]);
  } else fail(`unknown argument ${argv[i]}`);
}

function fail(msg) {
  process.stderr.write(`mpvm: ${msg}\n`);
  process.exit(2);
}

// Console: buffer bytes, write whole lines synchronously (so output survives a hang + kill).
let buf = [];
function flush() {
  let b = Buffer.from(buf);
  buf = [];
  while (b.length) {
    try {
      b = b.subarray(fs.writeSync(1, b));
    } catch (e) {
      if (e.code !== "EAGAIN") throw e;
    }
  }
}
function putc(bytes) {
  const c = bytes[0]; // linebuffer: false hands us one byte at a time, as a Uint8Array
  buf.push(c);
  if (c === 10 || buf.length >= 8192) flush();
}

const mp = await loadMicroPython({ heapsize, stdout: putc, stderr: putc, linebuffer: false });

function copyTree(host, vm) {
  mp.FS.mkdirTree(vm);
  for (const ent of fs.readdirSync(host, { withFileTypes: true })) {
    if (ent.name === "__pycache__" || ent.name.startsWith(".")) continue;
    const h = path.join(host, ent.name);
    const v = vm.replace(/\/$/, "") + "/" + ent.name;
    if (ent.isDirectory()) copyTree(h, v);
    else if (ent.name.endsWith(".py")) mp.FS.writeFile(v, fs.readFileSync(h));
  }
}
try {
  for (const [vm, host] of paths) copyTree(host, vm);
} catch (e) {
  fail(String(e.message || e));
}

const setup = [
  "import sys",
  ...paths.map(([vm]) => `if ${JSON.stringify(vm)} not in sys.path: sys.path.append(${JSON.stringify(vm)})`),
  "import asyncio",
  "asyncio._mpvm_pending = []",
  "asyncio.run = asyncio._mpvm_pending.append",
  "del sys, asyncio",
].join("\n");
const drain = "import asyncio\nwhile asyncio._mpvm_pending:\n    await asyncio._mpvm_pending.pop(0)\ndel asyncio";

let code = 0;
try {
  mp.runPython(setup);
  await mp.runPythonAsync(fs.readFileSync(0, "utf8"));
  await mp.runPythonAsync(drain);
} catch (e) {
  if (e.name !== "PythonError") {
    flush();
    process.stderr.write(`mpvm: ${e.stack || e}\n`);
    process.exit(2);
  }
  const last = e.message.trim().split("\n").pop();
  if (!(e.type === "SystemExit" && /^SystemExit(: (0|None))?$/.test(last))) {
    flush();
    process.stderr.write(`${MARKER} ${e.type}\n${e.message}`);
    code = 1;
  }
}
flush();
process.exit(code);
