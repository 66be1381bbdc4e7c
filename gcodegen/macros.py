"""The start / end G-code template language: `{name}` placeholders and the common subset of PrusaSlicer's
macro language (src/libslic3r/PlaceholderParser.cpp), evaluated when the G-code is written.

    {name}  {section.key}  {name[0]}            a value (lists: an element)
    {max_layer_z + 10}  {min(a, b)}  {int(x)}  an expression: + - * / %, unary - and !, parentheses,
                                                min, max, int, round, "strings", numbers, true, false
    {if cond}…{elsif cond}…{else}…{endif}       conditionals, nested; cond: == != <> < > <= >=,
                                                =~ /regex/ and !~ /regex/ (whole-string match),
                                                and or not && || !, cond ? a : b
    {{  }}                                      a literal brace

Semantics follow PrusaSlicer's: integer arithmetic stays integer (7 / 2 = 3), numbers compare within
1e-8, `+` with a string concatenates, a regular expression must match the whole string. Numbers in a
condition count as true when not 0 (PrusaSlicer's booleans arrive as 0 / 1 from an .ini). A line holding
nothing but an {if}/{elsif}/{else}/{endif} tag is dropped with its line break.

Everything else is refused with a one-line UserError naming the construct and the template's line:
variables (local, global, assignments, repeat), statements separated by ';', `then` blocks, the
functions this subset does not evaluate (digits, one_of, interpolate_table, random, …), an unclosed
'{', a lone '}', an unknown name, a value that would carry a line break into the G-code.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from gcodegen.profile import LINE_BREAKS
from holeopt.errors import UserError

CONTROL = ("if", "elsif", "else", "endif")
FUNCTIONS = ("min", "max", "int", "round")
#: PrusaSlicer constructs outside the subset -> how to say what they are
UNSUPPORTED = {
    "local": "variable declarations (local)",
    "global": "variable declarations (global)",
    "repeat": "repeat()",
    "then": "{if … then …} statement blocks",
    "digits": "the digits() function",
    "zdigits": "the zdigits() function",
    "random": "the random() function",
    "one_of": "the one_of() function",
    "interpolate_table": "the interpolate_table() function",
    "is_nil": "the is_nil() function",
    "empty": "the empty() function",
    "size": "the size() function",
    "switch": "switch blocks",
}
KEYWORDS = set(CONTROL) | set(FUNCTIONS) | {"and", "or", "not", "true", "false"} | set(UNSUPPORTED)

_TOKEN = re.compile(
    r"""\s*(?:
      (?P<number>(?:\d+\.\d*|\.\d+|\d+)(?:[eE][+-]?\d+)?)
    | (?P<name>[A-Za-z_][A-Za-z0-9_]*(?:\.[A-Za-z_][A-Za-z0-9_]*)?)
    | (?P<string>"(?:[^"\\\n]|\\.)*")
    | (?P<op>==|!=|<>|<=|>=|=~|!~|&&|\|\||[-+*/%()<>!?:,\[\]=;])
    | (?P<close>\})
    | (?P<other>\S)
    )""",
    re.X,
)
_REGEX = re.compile(r"\s*/((?:[^/\\\n]|\\.)*)/")


@dataclass
class _Token:
    kind: str  # number, name, string, regex, op, end
    text: str
    start: int  # offset in the template
    end: int


@dataclass
class Block:
    """One {…} of a template: its tokens (without the braces), where it is, and what it is."""

    tokens: list
    start: int  # offset of '{'
    end: int  # offset after '}'
    line: int
    kind: str = "expr"  # expr | if | elsif | else | endif


@dataclass
class Template:
    """A parsed template: text pieces and blocks in order (`pieces`: str or Block)."""

    text: str
    where: str
    pieces: list = field(default_factory=list)


def _fail(where: str, line: int, message: str) -> UserError:
    return UserError(f"{where} line {line}: {message}")


def _line_of(text: str, offset: int) -> int:
    return text.count("\n", 0, offset) + 1


def _scan_block(text: str, start: int, where: str) -> Block:
    """The block opening at text[start] == '{': tokens up to its '}' (strings and regexes may hold braces)."""
    line = _line_of(text, start)
    pos = start + 1
    tokens: list[_Token] = []
    while True:
        if tokens and tokens[-1].kind == "op" and tokens[-1].text in ("=~", "!~"):
            m = _REGEX.match(text, pos)
            if not m:
                raise _fail(where, line, "=~ and !~ need a /regular expression/ on their right")
            tokens.append(_Token("regex", m.group(1), m.start(1) - 1, m.end()))
            pos = m.end()
            continue
        m = _TOKEN.match(text, pos)
        if m is None or m.lastgroup is None or "\n" in text[pos : m.start(m.lastgroup)]:
            raise _fail(where, line, "unclosed '{' (a macro ends with '}' on the same line; write {{ for a literal brace)")
        kind = m.lastgroup
        if kind == "close":
            block = Block(tokens, start, m.end(), line)
            break
        if kind == "other":
            raise _fail(where, line, f"unexpected character {m.group(kind)!r} in {{{text[start + 1 : m.end()]}…}}")
        tokens.append(_Token(kind, m.group(kind), m.start(kind), m.end(kind)))
        pos = m.end()
    first = tokens[0].text if tokens and tokens[0].kind == "name" else ""
    if first in CONTROL:
        block.kind = first
    return block


def parse(text: str, where: str = "G-code") -> Template:
    """Split `text` into literal text and blocks; UserError on an unclosed '{' or a lone '}'. A line that
    holds nothing but one {if}/{elsif}/{else}/{endif} tag (and blanks) is dropped with its line break."""
    template = _split(text, where)
    pieces = template.pieces
    for k, block in enumerate(pieces):
        if not isinstance(block, Block) or block.kind == "expr":
            continue
        start = text.rfind("\n", 0, block.start) + 1
        end = text.find("\n", block.end)
        end = len(text) if end < 0 else end
        if text[start : block.start].strip(" \t") or text[block.end : end].strip(" \t"):
            continue
        # alone on its line: the neighbours hold only blanks on this line (and are text, not blocks)
        if k > 0 and isinstance(pieces[k - 1], str):
            pieces[k - 1] = pieces[k - 1].rstrip(" \t")
        if k + 1 < len(pieces) and isinstance(pieces[k + 1], str):
            rest = pieces[k + 1].lstrip(" \t")
            pieces[k + 1] = rest[1:] if rest.startswith("\n") else rest
    return template


def _split(text: str, where: str) -> Template:
    template = Template(text, where)
    buf: list[str] = []
    i = 0
    n = len(text)
    while i < n:
        ch = text[i]
        if ch == "{" and text.startswith("{{", i):
            buf.append("{")
            i += 2
        elif ch == "}" and text.startswith("}}", i):
            buf.append("}")
            i += 2
        elif ch == "{":
            if buf:
                template.pieces.append("".join(buf))
                buf = []
            block = _scan_block(text, i, where)
            template.pieces.append(block)
            i = block.end
        elif ch == "}":
            raise _fail(where, _line_of(text, i), "'}' without its '{' (write }} for a literal brace)")
        else:
            j = min((k for k in (text.find("{", i), text.find("}", i)) if k >= 0), default=n)
            buf.append(text[i:j])
            i = j
    if buf:
        template.pieces.append("".join(buf))
    return template


# ---------------------------------------------------------------------------------------------
# expressions


class _Parser:
    """Recursive descent over one block's tokens into a small tree of tuples."""

    def __init__(self, tokens: list, where: str, line: int):
        self.tokens, self.i, self.where, self.line = tokens, 0, where, line

    def fail(self, message: str) -> UserError:
        return _fail(self.where, self.line, message)

    def peek(self, *texts: str) -> bool:
        t = self.tokens[self.i] if self.i < len(self.tokens) else None
        return t is not None and t.kind in ("op", "name") and t.text in texts

    def take(self) -> _Token:
        if self.i >= len(self.tokens):
            raise self.fail("the expression ends too early")
        t = self.tokens[self.i]
        self.i += 1
        return t

    def expect(self, text: str) -> None:
        t = self.take()
        if t.text != text:
            raise self.fail(f"expected {text!r}, found {t.text!r}")

    def whole(self):
        node = self.ternary()
        if self.i < len(self.tokens):
            t = self.tokens[self.i]
            if t.text == ";":
                raise self.fail("several statements in one {…} (';') are not supported; write one expression per {…}")
            if t.text == "=":
                raise self.fail("assignments are not supported (stl2gcode evaluates expressions only)")
            if t.kind == "name" and t.text in UNSUPPORTED:
                raise self.fail(f"{UNSUPPORTED[t.text]} are not supported by stl2gcode's macro subset")
            raise self.fail(f"unexpected {t.text!r} after the expression")
        return node

    def ternary(self):
        cond = self.logical_or()
        if self.peek("?"):
            self.take()
            a = self.ternary()
            self.expect(":")
            b = self.ternary()
            return ("?", cond, a, b)
        return cond

    def logical_or(self):
        node = self.logical_and()
        while self.peek("or", "||"):
            self.take()
            node = ("or", node, self.logical_and())
        return node

    def logical_and(self):
        node = self.equality()
        while self.peek("and", "&&"):
            self.take()
            node = ("and", node, self.equality())
        return node

    def equality(self):
        node = self.relational()
        while self.peek("==", "!=", "<>", "=~", "!~"):
            op = self.take().text
            if op in ("=~", "!~"):
                t = self.take()
                try:
                    pattern = re.compile(t.text, re.S)  # boost's default: '.' matches a line break too
                except re.error as exc:
                    raise self.fail(f"/{t.text}/ is not a regular expression ({exc})") from None
                node = (op, node, pattern)
            else:
                node = ("!=" if op == "<>" else op, node, self.relational())
        return node

    def relational(self):
        node = self.additive()
        while self.peek("<", ">", "<=", ">="):
            op = self.take().text
            node = (op, node, self.additive())
        return node

    def additive(self):
        node = self.multiplicative()
        while self.peek("+", "-"):
            op = self.take().text
            node = (op, node, self.multiplicative())
        return node

    def multiplicative(self):
        node = self.unary()
        while self.peek("*", "/", "%"):
            op = self.take().text
            node = (op, node, self.unary())
        return node

    def unary(self):
        if self.peek("-"):
            self.take()
            return ("neg", self.unary())
        if self.peek("+"):
            self.take()
            return self.unary()
        if self.peek("!", "not"):
            self.take()
            return ("not", self.unary())
        return self.primary()

    def primary(self):
        t = self.take()
        if t.kind == "number":
            return ("const", float(t.text) if any(c in t.text for c in ".eE") else int(t.text))
        if t.kind == "string":
            return ("const", _unescape(t.text[1:-1]))
        if t.kind == "op" and t.text == "(":
            node = self.ternary()
            self.expect(")")
            return node
        if t.kind == "name":
            if t.text in ("true", "false"):
                return ("const", t.text == "true")
            if t.text in UNSUPPORTED:
                raise self.fail(f"{UNSUPPORTED[t.text]} are not supported by stl2gcode's macro subset "
                                "(if/elsif/else/endif, arithmetic, comparisons, min/max/int/round, values)")
            if t.text in CONTROL:
                raise self.fail(f"{{{t.text}}} where a value should be")
            if t.text in FUNCTIONS:
                self.expect("(")
                args = [self.ternary()]
                while self.peek(","):
                    self.take()
                    args.append(self.ternary())
                self.expect(")")
                if len(args) != (2 if t.text in ("min", "max") else 1):
                    raise self.fail(f"{t.text}() takes {2 if t.text in ('min', 'max') else 1} argument(s)")
                return ("call", t.text, args)
            index = None
            if self.peek("["):
                self.take()
                index = self.additive()
                self.expect("]")
            return ("var", t.text, index)
        raise self.fail(f"unexpected {t.text!r}")


_ESCAPES = {"n": "\n", "t": "\t", "r": "\r"}


def _unescape(body: str) -> str:
    """A string literal's text: \\n, \\t, \\r, \\uXXXX, and a backslash before any other character."""
    return re.sub(r"\\(u[0-9A-Fa-f]{4}|.)", lambda m: chr(int(m.group(1)[1:], 16)) if len(m.group(1)) == 5
                  else _ESCAPES.get(m.group(1), m.group(1)), body)


def _number(v, what: str, fail) -> float | int:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise fail(f"{what} needs numbers, got {_show(v)}")
    return v


def _show(v) -> str:
    return f'"{v}"' if isinstance(v, str) else repr(v)


def _truth(v, fail) -> bool:
    if isinstance(v, bool):
        return v
    if isinstance(v, (int, float)):
        return v != 0
    raise fail(f"{_show(v)} is not a condition (true or false)")


class _Evaluator:
    def __init__(self, variables: Mapping[str, Any], where: str, line: int, unknown: Callable[[str], UserError]):
        self.vars, self.where, self.line, self.unknown = variables, where, line, unknown

    def fail(self, message: str) -> UserError:
        return _fail(self.where, self.line, message)

    def value(self, node):
        kind = node[0]
        if kind == "const":
            return node[1]
        if kind == "var":
            _, name, index = node
            if name not in self.vars:
                raise self.unknown(name)
            v = self.vars[name]
            if index is None:
                return v
            i = self.value(index)
            if isinstance(i, bool) or not isinstance(i, (int, float)) or int(i) != i:
                raise self.fail(f"{name}[…]: the index must be a whole number")
            items = v if isinstance(v, (tuple, list)) else (v,)
            if not 0 <= int(i) < len(items):
                raise self.fail(f"{name}[{int(i)}]: {name} has {len(items)} value(s)")
            return items[int(i)]
        if kind == "neg":
            return -_number(self.value(node[1]), "unary minus", self.fail)
        if kind == "not":
            return not _truth(self.value(node[1]), self.fail)
        if kind == "?":
            return self.value(node[2]) if _truth(self.value(node[1]), self.fail) else self.value(node[3])
        if kind == "and":
            return _truth(self.value(node[1]), self.fail) and _truth(self.value(node[2]), self.fail)
        if kind == "or":
            return _truth(self.value(node[1]), self.fail) or _truth(self.value(node[2]), self.fail)
        if kind == "call":
            args = [self.value(a) for a in node[2]]
            nums = [_number(a, f"{node[1]}()", self.fail) for a in args]
            if node[1] == "min":
                return min(nums)
            if node[1] == "max":
                return max(nums)
            if node[1] == "int":
                return int(nums[0])
            return int(math.floor(abs(nums[0]) + 0.5)) * (1 if nums[0] >= 0 else -1)  # C's round: half away from 0
        a = self.value(node[1])
        if kind in ("=~", "!~"):
            if not isinstance(a, str):
                a = format_value(a)
            matched = node[2].fullmatch(a) is not None
            return matched if kind == "=~" else not matched
        b = self.value(node[2])
        if kind == "+" and (isinstance(a, str) or isinstance(b, str)):
            return (a if isinstance(a, str) else format_value(a)) + (b if isinstance(b, str) else format_value(b))
        if kind in ("==", "!=", "<", ">", "<=", ">="):
            return self.compare(kind, a, b)
        x, y = _number(a, kind, self.fail), _number(b, kind, self.fail)
        both_int = isinstance(x, int) and isinstance(y, int)
        if kind == "+":
            return x + y
        if kind == "-":
            return x - y
        if kind == "*":
            return x * y
        if y == 0:
            raise self.fail("division by zero")
        if kind == "/":
            return int(x / y) if both_int else x / y  # C++: integer division truncates
        return int(math.fmod(x, y)) if both_int else math.fmod(x, y)

    def compare(self, op: str, a, b) -> bool:
        if isinstance(a, str) and isinstance(b, str):
            return {"==": a == b, "!=": a != b, "<": a < b, ">": a > b, "<=": a <= b, ">=": a >= b}[op]
        if isinstance(a, str) or isinstance(b, str):
            raise self.fail(f"cannot compare {_show(a)} with {_show(b)}")
        x, y = float(_number(a, op, self.fail)), float(_number(b, op, self.fail))
        equal = abs(x - y) < 1e-8
        return {"==": equal, "!=": not equal, "<": x < y and not equal, ">": x > y and not equal,
                "<=": x < y or equal, ">=": x > y or equal}[op]


def format_value(v: Any) -> str:
    """How a value prints in G-code: numbers with up to 3 decimals and no trailing zeros (215, 0.4),
    booleans 1 / 0, lists comma-separated."""
    if isinstance(v, bool):
        return "1" if v else "0"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        s = f"{v:.3f}"
        if s.startswith("-") and float(s) == 0.0:
            s = s[1:]
        if "." in s:
            s = s.rstrip("0").rstrip(".")
        return "0" if s in ("", "-0") else s
    if isinstance(v, (tuple, list)):
        return ",".join(format_value(x) for x in v)
    return str(v)


def _compile(template: Template):
    """[(kind, payload)]: ("text", str) | ("expr", (tree, line)) | ("if", [(cond tree | None, body), ...], line)."""
    stack: list[tuple[list, list]] = []  # (branches of the open if, the body being filled), per nesting level
    root: list = []
    body = root
    where = template.where
    for piece in template.pieces:
        if isinstance(piece, str):
            body.append(("text", piece))
            continue
        if piece.kind == "expr":
            if not piece.tokens:
                raise _fail(where, piece.line, "empty {} (write {{}} for literal braces)")
            body.append(("expr", (_Parser(piece.tokens, where, piece.line).whole(), piece.line)))
            continue
        rest = piece.tokens[1:]
        cond = None
        if piece.kind in ("if", "elsif"):
            if not rest:
                raise _fail(where, piece.line, f"{{{piece.kind}}} needs a condition")
            if rest and rest[-1].kind == "name" and rest[-1].text == "then":
                raise _fail(where, piece.line, f"{UNSUPPORTED['then']} are not supported; write {{if cond}}text{{endif}}")
            cond = _Parser(rest, where, piece.line).whole()
        elif rest:
            raise _fail(where, piece.line, f"{{{piece.kind}}} takes no condition")
        if piece.kind == "if":
            branches: list = [(cond, [], piece.line)]
            body.append(("if", branches, piece.line))
            stack.append((branches, body))
            body = branches[0][1]
        elif piece.kind in ("elsif", "else"):
            if not stack:
                raise _fail(where, piece.line, f"{{{piece.kind}}} without an {{if}}")
            branches = stack[-1][0]
            if branches[-1][0] is None:
                raise _fail(where, piece.line, f"{{{piece.kind}}} after {{else}}")
            branches.append((cond if piece.kind == "elsif" else None, [], piece.line))
            body = branches[-1][1]
        else:  # endif
            if not stack:
                raise _fail(where, piece.line, "{endif} without an {if}")
            _, body = stack.pop()
    if stack:
        raise _fail(where, stack[-1][0][0][2], "{if} without its {endif}")
    return root


def _names(tree, out: set) -> set:
    if isinstance(tree, tuple):
        if tree and tree[0] == "var":
            out.add(tree[1])
            _names(tree[2], out)
        else:
            for t in tree[1:]:
                if isinstance(t, list):
                    for u in t:
                        _names(u, out)
                else:
                    _names(t, out)
    return out


def names(text: str, where: str = "G-code") -> set[str]:
    """Every variable name the template refers to (in any branch)."""
    out: set[str] = set()

    def walk(nodes):
        for kind, payload, *rest in nodes:
            if kind == "expr":
                _names(payload[0], out)
            elif kind == "if":
                for cond, body, _ in payload:
                    _names(cond, out)
                    walk(body)

    walk(_compile(parse(text, where)))
    return out


def render(text: str, variables: Mapping[str, Any], where: str = "G-code",
           unknown: Callable[[str], UserError] | None = None, refused: Mapping[str, str] | None = None) -> str:
    """Evaluate the template with `variables` (name -> str, int, float, bool or a tuple of them).

    Every name referred to (in any branch) must be a variable (`unknown(name)` makes the error) and not
    one of `refused` (name -> why); no value may put a line break into the text.
    """
    template = parse(text, where)
    tree = _compile(template)

    def default_unknown(name: str) -> UserError:
        return UserError(f"{where}: unknown placeholder {{{name}}}")

    make_unknown = unknown or default_unknown
    for name in sorted(names(text, where)):
        if refused and name in refused:
            raise UserError(f"{where}: {{{name}}} cannot be used here: {refused[name]}")
        if name not in variables:
            raise make_unknown(name)
    out: list[str] = []

    def run(nodes):
        for kind, payload, *rest in nodes:
            if kind == "text":
                out.append(payload)
            elif kind == "expr":
                node, line = payload
                value = _Evaluator(variables, where, line, make_unknown).value(node)
                textual = format_value(value)
                if any(ch in LINE_BREAKS for ch in textual):
                    what = f"{{{node[1]}}}" if node[0] == "var" else "the value"
                    raise _fail(where, line, f"{what} holds a line break; it would end the G-code line there")
                out.append(textual)
            else:
                for cond, body, line in payload:
                    if cond is None or _truth(_Evaluator(variables, where, line, make_unknown).value(cond),
                                              lambda m, line=line: _fail(where, line, m)):
                        run(body)
                        break

    run(tree)
    return "".join(out)


def segments(text: str, where: str = "G-code") -> list[tuple[str, Any]]:
    """The template as written, after checking it as `render` parses it: ("text", raw text),
    ("brace", "{" or "}") for '{{' / '}}', ("block", Block) in order; for moving a template between
    dialects (PrusaSlicer's and ours) without evaluating it."""
    _compile(parse(text, where))  # the structure and every expression must be valid
    out: list[tuple[str, Any]] = []
    pos = 0
    for piece in _split(text, where).pieces:  # offsets in `text` as written
        if isinstance(piece, str):
            continue
        out.extend(_text_segments(text[pos : piece.start]))
        out.append(("block", piece))
        pos = piece.end
    out.extend(_text_segments(text[pos:]))
    return out


def _text_segments(span: str) -> list[tuple[str, str]]:
    return [("brace", p[0]) if p in ("{{", "}}") else ("text", p) for p in re.split(r"(\{\{|\}\})", span) if p]


def single_reference(block: Block) -> str | None:
    """The name when the block is nothing but one variable without an index ({name}), else None."""
    t = block.tokens
    return t[0].text if len(t) == 1 and t[0].kind == "name" and t[0].text not in KEYWORDS else None


def rewrite(text: str, reference: Callable[[str, str | None, int], str], where: str = "G-code",
            literal: Callable[[str], str] = lambda s: s, brace: Callable[[str], str] | None = None) -> str:
    """`text` with every variable reference in its blocks replaced by `reference(name, index source or
    None, line)` (source text of the replacement), literal text passed through `literal`, and '{{' / '}}'
    through `brace` (default: kept as '{{' / '}}'). Everything else in a block is kept as written."""
    out: list[str] = []
    for kind, value in segments(text, where):
        if kind == "text":
            out.append(literal(value))
        elif kind == "brace":
            out.append(brace(value) if brace else value * 2)
        else:
            out.append("{" + rewrite_block(text, value, reference) + "}")
    return "".join(out)


def rewrite_block(text: str, block: Block, reference: Callable[[str, str | None, int], str]) -> str:
    """The source of `block` (without its braces) with each variable reference replaced by
    `reference(name, index source or None, line)`."""
    tokens = block.tokens
    out: list[str] = []
    pos = block.start + 1
    i = 0
    while i < len(tokens):
        t = tokens[i]
        if t.kind == "name" and t.text not in KEYWORDS and not (i + 1 < len(tokens) and tokens[i + 1].text == "("):
            out.append(text[pos : t.start])
            end = t.end
            index = None
            if i + 1 < len(tokens) and tokens[i + 1].text == "[":
                depth, j = 0, i + 1
                while j < len(tokens):
                    depth += {"[": 1, "]": -1}.get(tokens[j].text, 0)
                    if depth == 0:
                        break
                    j += 1
                if j >= len(tokens):
                    raise _fail("G-code", block.line, f"{t.text}[ without its ]")
                index = text[tokens[i + 1].end : tokens[j].start].strip()
                end = tokens[j].end
                i = j
            out.append(reference(t.text, index, block.line))
            pos = end
        i += 1
    out.append(text[pos : block.end - 1])
    return "".join(out)
