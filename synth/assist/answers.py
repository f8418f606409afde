"""Understanding the user's answers: quantities with units and number words, options matched
robustly (synonyms, typos, "the second one"), refusals; anything else is a clear re-ask.

::

    >>> parse_quantity("point seven inches", "mm").value
    17.78
    >>> parse_quantity("five newtons", "N").text
    '5 N'
    >>> parse_quantity("2 mm", "N").reason
    "I need a force, and '2 mm' is a length"
    >>> OPTIONS = [Option("fine", ("fine", "smooth")), Option("rough", ("rough", "coarse"))]
    >>> match_option("a smoth one please", OPTIONS).choice
    'fine'
    >>> match_option("I don't know", OPTIONS).refused
    True

Numbers: digits (``2``, ``0.7``, ``2,5``) or words (``two``, ``point seven``, ``one and a half``,
``three quarters``), read by text2num (a maintained number-words parser) after a little
normalisation. Units: pint (``mm``, ``inches``, ``N``, ``mm/s``, ``percent``...), with common
spellings and typos mapped to pint's names by rapidfuzz; a bare number is in the question's
unit. Options: every label and synonym of every option is looked for in the answer, whole
words first (the longest phrase wins), then the answer's words all within one option's name
("the rotor blade" for "rotor blade section"), then fuzzily (rapidfuzz ratio or Damerau-Levenshtein similarity >= 79 on word n-grams);
two options that match equally well are an ambiguity, and the question is asked again.
"""
from __future__ import annotations

import math
import re
import unicodedata
from dataclasses import dataclass, field
from functools import lru_cache

import pint
from rapidfuzz import fuzz, process
from rapidfuzz.distance import DamerauLevenshtein
from text_to_num import alpha2digit

__all__ = ["Option", "OptionAnswer", "QuantityAnswer", "convert", "is_refusal", "match_option", "normalise", "parse_quantity"]

_REFUSALS = ("i don't know", "i dont know", "don't know", "dont know", "no idea", "not sure", "dunno", "skip",
             "you decide", "you choose", "whatever", "no clue", "pass", "i can't say", "cant say", "can't say",
             "never mind", "nevermind", "i have no idea", "unsure", "not a clue", "beats me", "?")

#: Unit spellings users write, by the pint unit they mean.
_UNIT_WORDS: dict[str, tuple[str, ...]] = {
    "millimeter": ("mm", "millimeter", "millimeters", "millimetre", "millimetres", "mils", "millis"),
    "centimeter": ("cm", "centimeter", "centimeters", "centimetre", "centimetres"),
    "meter": ("m", "meter", "meters", "metre", "metres"),
    "micrometer": ("um", "µm", "micron", "microns", "micrometer", "micrometers", "micrometre", "micrometres"),
    "inch": ("in", "inch", "inches", '"', "inchs"),
    "newton": ("n", "newton", "newtons", "nt"),
    "kilonewton": ("kn", "kilonewton", "kilonewtons"),
    "kilogram_force": ("kgf", "kilogram force", "kilo force", "kp"),
    "pound_force": ("lbf", "pound", "pounds", "lb", "lbs", "pound force"),
    "millimeter / second": ("mm/s", "mm per second", "millimeters per second", "millimetres per second",
                            "mm per sec", "mm/sec", "mmps"),
    "centimeter / second": ("cm/s", "cm per second", "centimeters per second", "centimetres per second"),
    "meter / second": ("m/s", "meters per second", "metres per second", "m per second"),
    "inch / second": ("in/s", "inches per second", "ips"),
    "percent": ("%", "percent", "per cent", "pct", "percentage"),
}
_SPELLINGS = {spelling: unit for unit, spellings in _UNIT_WORDS.items() for spelling in spellings}
_NUMBER = r"-?(?:\d+(?:\.\d*)?|\.\d+)"
_FRACTIONS = {"half": 0.5, "halves": 0.5, "quarter": 0.25, "quarters": 0.25, "third": 1 / 3, "thirds": 1 / 3,
              "tenth": 0.1, "tenths": 0.1}
_FILLER = {"it's", "its", "it", "is", "use", "an", "a", "the", "please", "i", "want", "let's", "lets", "do", "go",
           "with", "we", "should", "would", "like", "i'd", "think", "maybe", "um", "uh", "er", "ok", "okay",
           "thanks", "thank", "you", "one", "that", "this", "of", "to", "for", "make", "set", "be", "take",
           "choose", "pick", "select", "my", "our", "me", "some", "just", "how", "about", "say"}
_ORDINALS = {"first": 0, "1st": 0, "second": 1, "2nd": 1, "third": 2, "3rd": 2, "fourth": 3, "4th": 3,
             "fifth": 4, "5th": 4, "last": -1}


@lru_cache(maxsize=1)
def _units() -> pint.UnitRegistry:
    return pint.UnitRegistry()


def normalise(text: str) -> str:
    """Lower case, NFKC, curly quotes straightened, runs of spaces collapsed."""
    text = unicodedata.normalize("NFKC", text).replace("\u2019", "'").replace("\u2018", "'").lower()
    return re.sub(r"\s+", " ", text).strip()


def is_refusal(text: str) -> bool:
    """Whether the answer declines to answer (``I don't know``, ``skip``, an empty answer)."""
    t = normalise(text).strip(" .!")
    return not t or any(t == r or t.startswith(r + " ") or t.endswith(" " + r) or f" {r} " in f" {t} "
                        for r in _REFUSALS if r != "?") or t == "?"


# ------------------------------------------------------------------------ quantities
@dataclass(frozen=True)
class QuantityAnswer:
    """A parsed quantity in the question's unit (``value``; ``text`` for the confirmation), or why not
    (``reason``, the re-ask); ``refused`` for a refusal."""

    value: float | None = None
    unit: str = ""
    text: str = ""
    reason: str = ""
    refused: bool = False

    @property
    def ok(self) -> bool:
        return self.value is not None


def _words_to_digits(text: str) -> str:
    t = re.sub(r"(\d),(\d{1,2})\b", r"\1.\2", text)                      # 2,5 mm: a decimal comma
    t = re.sub(r"\s*(?:\bper\b|/)\s*(?:seconds?|secs?|s)\b", "/s", t)        # before "second" becomes 2nd
    t = re.sub(r"(?<![\w.])(\d+)\s*/\s*(\d+)(?![\w.])",
               lambda m: f"{int(m[1]) / int(m[2]):g}" if int(m[2]) else m[0], t)   # 1/2 mm
    t = re.sub(r"(^|[^\w.])point\b", r"\1zero point", t)                  # point seven
    t = re.sub(r"\b(a|one) half\b|\bhalf an?\b|\bhalf\b", " 0.5 ", t) if "and a half" not in t else t
    t = alpha2digit(t, "en", threshold=0)
    t = re.sub(r"(\d+(?:\.\d+)?) and an? (half|quarter|third)\b",
               lambda m: f"{float(m[1]) + _FRACTIONS[m[2]]:g}", t)
    t = re.sub(r"(\d+(?:\.\d+)?) (halves|quarters|thirds|tenths|half|quarter|third|tenth)\b( of an?\b)?",
               lambda m: f"{float(m[1]) * _FRACTIONS[m[2]]:g}", t)
    t = re.sub(r"\ban? (quarter|third|tenth)\b( of an?\b)?", lambda m: f"{_FRACTIONS[m[1]]:g}", t)
    t = re.sub(r"(\d+) (\d+)(?:st|nd|rd|th)s?\b(?: of an?\b)?", lambda m: f"{int(m[1]) / int(m[2]):g}", t)
    t = re.sub(r"\ban? (\d+)(?:st|nd|rd|th)\b(?: of an?\b)?", lambda m: f"{1 / int(m[1]):g}", t)   # a tenth
    t = re.sub(r"\bminus (\d)", r"-\1", t)
    return re.sub(r"(\d)([a-zµ%\"])", r"\1 \2", t)                     # 2mm


def _unit_of(words: str) -> str | None:
    """The pint unit named by ``words`` (a spelling, a typo of one, or pint's own name), or None."""
    words = words.strip(" .,!")
    if not words:
        return None
    if words in _SPELLINGS:
        return _SPELLINGS[words]
    if words.endswith("/s") and len(words) > 2:                         # millimetres/s
        per = _unit_of(words[:-2])
        return None if per is None or "/" in per else f"{per} / second"
    if len(words) >= 4:
        best = process.extractOne(words, list(_SPELLINGS), scorer=fuzz.ratio, score_cutoff=80)
        if best is not None:
            return _SPELLINGS[best[0]]
    try:
        return str(_units().parse_units(words.replace(" per ", "/")))
    except Exception:  # pint raises several kinds for unknown names
        return None


def convert(value: float, unit: str, target: str) -> float:
    """``value`` in ``unit`` expressed in ``target`` (pint unit names)::

        convert(30, "percent", "")    # 0.3
        convert(15, "mm/s", "m/s")    # 0.015
    """
    return float(_units().Quantity(float(value), unit).to(target or "dimensionless").magnitude)


def _dimension(unit: str) -> str:
    dim = _units().Quantity(1, unit).dimensionality
    for name, example in (("a length", "m"), ("a force", "N"), ("a speed", "m/s"), ("a ratio", "percent"),
                          ("a time", "s"), ("an angle", "degree")):
        if _units().Quantity(1, example).dimensionality == dim:
            return name
    return f"a quantity of {dim}"


def parse_quantity(text: str, unit: str, low: float | None = None, high: float | None = None) -> QuantityAnswer:
    """``text`` as a quantity in ``unit`` (a pint unit: ``mm``, ``N``, ``mm/s``, ``percent``), within
    ``[low, high]`` if given (module docs)."""
    if is_refusal(text):
        return QuantityAnswer(refused=True, reason="I need a value to go on")
    t = _words_to_digits(normalise(text))
    numbers = list(re.finditer(_NUMBER + r"(?![\w.])", t))
    if not numbers:
        return QuantityAnswer(reason=f"I found no number in {text.strip()!r}")
    if len({float(m[0]) for m in numbers}) > 1:
        return QuantityAnswer(reason=f"{text.strip()!r} has several numbers; please give one")
    m = numbers[-1]
    value = float(m[0])
    after = t[m.end():]
    phrase = re.match(r"\s*([a-zµ%\"]+(?:/s\b)?(?:\s+force)?)", after)
    said = None
    if phrase:
        for cut in (phrase[1], phrase[1].split()[0]):     # "mm per second", else "mm"
            said = _unit_of(cut)
            if said is not None:
                break
    target = _units().Quantity(1, unit)
    if said is None:
        quantity = _units().Quantity(value, unit)
    else:
        quantity = _units().Quantity(value, said)
        if quantity.dimensionality != target.dimensionality:
            return QuantityAnswer(reason=f"I need {_dimension(unit)}, and {text.strip()!r} is {_dimension(said)}")
    converted = float(quantity.to(unit).magnitude)
    if not math.isfinite(converted):
        return QuantityAnswer(reason=f"{text.strip()!r} is not a finite number")
    converted = round(converted, 9)
    shown = f"{converted:.6g} {unit}"
    if low is not None and converted < low:
        return QuantityAnswer(reason=f"{shown} is less than the least I can do, {low:g} {unit}")
    if high is not None and converted > high:
        return QuantityAnswer(reason=f"{shown} is more than the most I can do, {high:g} {unit}")
    return QuantityAnswer(converted, unit, shown)


# ------------------------------------------------------------------------ options
@dataclass(frozen=True)
class Option:
    """An option of an option query: its key (an IRI) and the words that name it (label first)."""

    key: str
    words: tuple[str, ...]

    @property
    def label(self) -> str:
        return self.words[0] if self.words else self.key


@dataclass(frozen=True)
class OptionAnswer:
    """The option an answer chose (``choice``, its key), or why none (``reason``; ``refused``)."""

    choice: str | None = None
    reason: str = ""
    refused: bool = False
    score: float = 0.0
    candidates: tuple[str, ...] = field(default=())

    @property
    def ok(self) -> bool:
        return self.choice is not None


def _tokens(text: str) -> list[str]:
    return re.findall(r"[a-z0-9µ]+(?:'[a-z]+)?", text)


def _phrase_in(phrase: str, text: str) -> bool:
    return re.search(r"(?<![a-z0-9])" + re.escape(phrase) + r"(?![a-z0-9])", text) is not None


def match_option(text: str, options: list[Option]) -> OptionAnswer:
    """The option ``text`` names (module docs)."""
    if not options:
        return OptionAnswer(reason="there is nothing to choose from")
    t = normalise(text).strip(" .!")
    hits = []                                # whole phrases first; a phrase inside a longer one does not count
    for option in options:
        for word in option.words:
            w = normalise(word)
            for m in re.finditer(r"(?<![a-z0-9])" + re.escape(w) + r"(?![a-z0-9])", t) if w else ():
                hits.append((option.key, m.start(), m.end()))
    kept = {key for key, a, b in hits
            if not any(k != key and a2 <= a and b <= b2 and b2 - a2 > b - a for k, a2, b2 in hits)}
    if len(kept) == 1:
        return OptionAnswer(kept.pop(), score=100.0)
    if kept:
        return _ambiguous(text, options, sorted(kept))
    if is_refusal(text):
        return OptionAnswer(refused=True, reason="I need a choice to go on")
    tokens = [w for w in _tokens(t)]
    content = [w for w in tokens if w not in _FILLER]
    partial = {}                             # words of an option's longer name ("the rotor blade")
    for option in options:                   # names of up to 3 words ("glass fibre reinforced plastic" is no "plastic")
        names = [set(_tokens(normalise(word))) - _FILLER for word in option.words]
        names = [name for name in names if len(name) <= 3]
        hits = max((sum(any(_similarity(c, n) >= 80 for n in name) for c in content) for name in names), default=0)
        if content and hits == len(content):
            partial[option.key] = hits
    if partial:
        best = max(partial.values())
        winners = [k for k, v in partial.items() if v == best]
        if len(winners) == 1:
            return OptionAnswer(winners[0], score=90.0)
    ordinal = [_ORDINALS[w] for w in tokens if w in _ORDINALS]
    numbers = [int(w) for w in tokens if w.isdigit()]
    if ordinal or (numbers and len(tokens) <= 3):
        index = ordinal[0] if ordinal else numbers[0] - 1
        if -len(options) <= index < len(options):
            return OptionAnswer(options[index].key, score=100.0)
    grams = {" ".join(content[i:i + n]) for n in (1, 2, 3) for i in range(len(content) - n + 1)}
    scores = {}
    for option in options:
        for word in option.words:
            w = normalise(word)
            if len(w) < 3:
                continue
            for gram in grams:
                if abs(len(gram) - len(w)) > max(3, len(w) // 3):
                    continue
                score = _similarity(gram, w)
                if len(w) <= 4 and len(gram) == len(w):      # one typo in a short word: 75
                    score += 4
                scores[option.key] = max(scores.get(option.key, 0.0), score)
    if scores:
        best = max(scores.values())
        if best >= 79:
            winners = [k for k, v in scores.items() if v >= best - 3]
            if len(winners) == 1:
                return OptionAnswer(winners[0], score=best)
            return _ambiguous(text, options, winners)
    labels = ", ".join(o.label for o in options)
    return OptionAnswer(reason=f"I did not understand {text.strip()!r}; the options are: {labels}")


def _similarity(a: str, b: str) -> float:
    """0..100: the better of rapidfuzz's ratio and a Damerau-Levenshtein similarity (a swap of two
    letters is one typo)."""
    if len(a) == len(b) and sorted(a) == sorted(b) and DamerauLevenshtein.distance(a, b) == 1:
        return 90.0                          # two neighbouring letters swapped ("yse")
    return max(fuzz.ratio(a, b), 100.0 * DamerauLevenshtein.normalized_similarity(a, b))


def _ambiguous(text: str, options: list[Option], keys: list[str]) -> OptionAnswer:
    names = " or ".join(o.label for o in options if o.key in keys)
    return OptionAnswer(reason=f"{text.strip()!r} could mean {names}; which one?", candidates=tuple(keys))
