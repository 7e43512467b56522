#!/usr/bin/env python3
"""Function lengths of the workspace's Rust code (a rough brace count from each `fn` line):
prints those over LIMIT lines (default 120), for the rule that no function outside tests
is longer. Usage: scripts/fn-lengths.py [LIMIT] [DIR...]
Skips code inside #[cfg(test)] modules and files under tests/ benches/ examples/."""
import re, sys, os
limit = int(sys.argv[1]) if len(sys.argv) > 1 else 120
roots = sys.argv[2:] or ['.']
fnre = re.compile(r'^\s*(pub(\([^)]*\))?\s+)?(const\s+)?(async\s+)?(unsafe\s+)?(extern\s+"C"\s+)?fn\s+(\w+)')
def strip(line):
    # drop strings and comments roughly
    line = re.sub(r'"(\\.|[^"\\])*"', '""', line)
    line = re.sub(r"'(\\.|[^'\\])'", "''", line)
    i = line.find('//')
    return line if i < 0 else line[:i]
for root in roots:
  for d, _, files in os.walk(root):
    if '/target' in d or '/.git' in d: continue
    parts = d.split('/')
    if 'tests' in parts or 'benches' in parts or 'examples' in parts or 'fuzz' in parts: continue
    for f in files:
        if not f.endswith('.rs'): continue
        p = os.path.join(d, f)
        lines = open(p, encoding='utf-8').read().split('\n')
        # find cfg(test) mod start
        test_start = len(lines)
        for i, l in enumerate(lines):
            if l.startswith('#[cfg(test)]') or l.startswith('#[cfg(all(test'):
                test_start = i; break
        i = 0
        while i < test_start:
            m = fnre.match(lines[i])
            if m:
                depth = 0; started = False; j = i
                while j < len(lines):
                    s = strip(lines[j])
                    if not started and ';' in s and '{' not in s: break
                    for ch in s:
                        if ch == '{': depth += 1; started = True
                        elif ch == '}': depth -= 1
                    if started and depth <= 0: break
                    j += 1
                n = j - i + 1
                if started and n > limit:
                    print(f'{n:5d} {p}:{i+1} {m.group(7)}')
            i += 1
