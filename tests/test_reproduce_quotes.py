"""The reproduce page's quotations, found in the dissertation's own text (issue 34).

The text (``../shared/papers/nyberg-2015-dissertation.txt``, or ``$EQUICYCLE_PAPERS``) is beside the project,
not in it: where it is absent the tests that need it are skipped with a message. The normalisation is pinned
on hand-written cases first, so that a quotation cannot pass by a normaliser that accepts anything.
"""

from __future__ import annotations

import pytest

from tasks.reproduce.quotes import Quote, all_quotes, dissertation_path, find, fragments, normalise


def test_normalise_makes_latex_and_unicode_one_spelling():
    assert normalise(r"$(1.3 \cdot 10^{-5}, 9.6 \cdot 10^{-5}, 0.02)$ %") == "(1.3 · 10^-5, 9.6 · 10^-5, 0.02)%"
    assert normalise("(1.3 · 10⁻⁵, 9.6 · 10⁻⁵, 0.02) %") == "(1.3 · 10^-5, 9.6 · 10^-5, 0.02)%"
    assert normalise(r"$E_{\text{recup}} = 1.33 \text{ MJ}$, the") == "E_recup = 1.33 MJ, the"
    assert normalise(r"$P_{\rm max} = 38.81$ kW") == "P_max = 38.81 kW"
    assert normalise("Perc. idle\t27\t12\n") == "Perc. idle 27 12"
    assert normalise(r"$\bar{F}_{air}$") == normalise("F̄_air") == "F_air"
    assert normalise(r"$(\alpha, \beta, \gamma)$") == "(α, β, γ)"


def test_find_wants_every_piece_in_order_and_a_digit_is_a_difference():
    text = normalise("the speed points at the start; later: 0.06%, 0.003%, and 0.001% for the MTF")
    assert find(text, 'p: "the speed points … 0.06%, 0.003%"') == []
    assert find(text, 'p: "0.06% … the speed points"') == ["the speed points"]  # out of order
    assert find(text, 'p: "0.06%, 0.004%"') == ["0.06%, 0.004%"]
    assert fragments("no quotation here") == []
    assert str(Quote("paper D §6.1", "x")) == 'paper D §6.1: "x"'


def _text():
    p = dissertation_path()
    if p is None:
        pytest.skip("the dissertation's text (../shared/papers/nyberg-2015-dissertation.txt) is not on this machine")
    return normalise(p.read_text(encoding="utf-8"))


def test_every_quotation_constant_is_in_the_dissertation():
    text = _text()
    missing = {k: find(text, str(q)) for k, q in all_quotes().items()}
    assert not {k: v for k, v in missing.items() if v}
    assert len(all_quotes()) > 50


@pytest.mark.slow
def test_every_tight_row_quotes_the_dissertation(reproduce_quick):
    """Issue 34's acceptance: each tight row quotes the sentence or cell it stands beside, with its place, and
    the quotation is in the dissertation (whitespace and LaTeX normalised); a row without one fails."""
    text = _text()
    _, _, doc, _ = reproduce_quick
    tight = [r for r in doc["rows"] if r["kind"] == "tight"]
    assert len(tight) >= 40
    for r in tight:
        assert fragments(r["quote"]), f"no quotation: {r['item']} {r['quantity']}"
        assert r["quote"].split('"')[0].strip().startswith(("paper", "§")), r["quote"]  # the place comes first
        assert not find(text, r["quote"]), (r["item"], r["quantity"], find(text, r["quote"]))
        assert "restated" not in r["quote"], r["quote"]
    quoted = [r for r in doc["rows"] if fragments(r["quote"])]
    for r in quoted:  # the other rows' quotations are the paper's too
        assert not find(text, r["quote"]), (r["item"], r["quantity"], find(text, r["quote"]))
