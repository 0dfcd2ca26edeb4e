"""Link flows of an EPANET network at the start of its simulation (t = 0), as `pipe_id,flow`
in the network's flow units (+ from node 1 to node 2), from EPANET 2.2's own solver
(libepanet22.so as shipped in the wntr wheel), through ctypes."""
import ctypes, sys
lib = ctypes.CDLL(sys.argv[1])
inp, out = sys.argv[2], sys.argv[3]
def ok(rc, what):
    if rc > 100:
        raise SystemExit(f"{what}: EPANET error {rc}")
ok(lib.ENopen(inp.encode(), b"/tmp/flows/report.txt", b""), "ENopen")
ok(lib.ENopenH(), "ENopenH")
ok(lib.ENinitH(0), "ENinitH")
t = ctypes.c_long(0)
ok(lib.ENrunH(ctypes.byref(t)), "ENrunH")
n = ctypes.c_int()
ok(lib.ENgetcount(2, ctypes.byref(n)), "ENgetcount")  # EN_LINKCOUNT
lines = ["pipe_id,flow"]
for i in range(1, n.value + 1):
    buf = ctypes.create_string_buffer(64)
    ok(lib.ENgetlinkid(i, buf), "ENgetlinkid")
    v = ctypes.c_float()
    ok(lib.ENgetlinkvalue(i, 8, ctypes.byref(v)), "ENgetlinkvalue")  # EN_FLOW
    lines.append(f"{buf.value.decode()},{v.value:.4f}")
lib.ENcloseH(); lib.ENclose()
open(out, "w").write("\n".join(lines) + "\n")
