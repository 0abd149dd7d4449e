"""Drive the dashboard like a clinician: sign in, read the list, open the subject, check the
charts, log a day and see the estimate move, get the API's errors next to the fields, run a
what-if forecast, alone and beside Hall's adult model; screenshot at the end (and on failure);
then the clinic view: the list sorted by what needs attention, at 1400 px and at 390 px.
Run by ``scripts/dashboard-e2e``.

    python -m tests.e2e.dashboard [--out runs/e2e] [--figure docs/figures]
"""

from __future__ import annotations

import argparse
import logging
import shutil
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import date
from pathlib import Path
from typing import Any

from selenium.common.exceptions import TimeoutException, WebDriverException
from selenium.webdriver import Chrome
from selenium.webdriver.common.action_chains import ActionChains
from selenium.webdriver.common.by import By
from selenium.webdriver.common.keys import Keys
from selenium.webdriver.remote.webelement import WebElement
from selenium.webdriver.support.ui import WebDriverWait

from tests.e2e.browser import chromium
from tests.e2e.service import Service, running_service

log = logging.getLogger("dashboard-e2e")
WAIT_S = 30.0
FORECAST_WAIT_S = 120.0
# the reference the browser draws (from GET /reference) against every issued reference_kg
REFERENCE_ATOL_KG = 1e-3  # both served to 0.001 kg (a half-way value may round either side)
CHART_IDS = ("chart-weight", "chart-composition", "chart-intake", "chart-activity")

CHART_STATE_JS = """
const canvas = document.getElementById(arguments[0]);
const chart = canvas && window.Chart ? Chart.getChart(canvas) : null;
if (!chart) return null;
const ctx = canvas.getContext('2d');
const pixels = ctx.getImageData(0, 0, canvas.width, canvas.height).data;
let inked = 0;
for (let i = 3; i < pixels.length; i += 16) if (pixels[i] > 0) inked++;
return {
  width: canvas.width, height: canvas.height, inked: inked,
  datasets: chart.data.datasets.map(d => ({label: d.label, n: d.data.length,
                                            points: d.label === 'Plan reference' ? d.data : null}))
};
"""

# the elements that stick out on the right of the window, innermost first (for a failure)
WIDEST_JS = """
return [...document.querySelectorAll('body *')]
  .filter(e => e.getBoundingClientRect().right > window.innerWidth + 1)
  .reverse().slice(0, 4).map(e => e.tagName + (e.id ? '#' + e.id : '') + '.' + e.className);
"""


class CheckFailed(AssertionError):
    pass


def check(condition: bool, message: str) -> None:
    if not condition:
        raise CheckFailed(message)


def console(driver: Chrome) -> list[dict[str, Any]]:
    """The browser console since the last call (goog:loggingPrefs in browser.py)."""
    entries: list[dict[str, Any]] = driver.get_log("browser")  # type: ignore[no-untyped-call]
    return entries


def epoch_day(iso: str) -> int:
    return (date.fromisoformat(iso) - date(1970, 1, 1)).days


@dataclass
class Flow:
    driver: Chrome
    service: Service
    out: Path
    notes: dict[str, Any] = field(default_factory=dict)

    # helpers

    def wait(self, predicate: Callable[[Chrome], Any], what: str, timeout: float = WAIT_S) -> Any:
        try:
            return WebDriverWait(self.driver, timeout, poll_frequency=0.1).until(predicate)
        except TimeoutException as exc:
            raise CheckFailed(f"timed out after {timeout:.0f} s waiting for {what}") from exc

    def find(self, css: str) -> WebElement:
        return self.driver.find_element(By.CSS_SELECTOR, css)

    def text(self, css: str) -> str:
        return str(self.find(css).text).strip()

    def wait_text(self, css: str, what: str, timeout: float = WAIT_S) -> str:
        def ready(d: Chrome) -> str | bool:
            found = d.find_elements(By.CSS_SELECTOR, css)
            return found[0].text.strip() or False if found else False

        return str(self.wait(ready, what, timeout))

    def js(self, script: str, *args: Any) -> Any:
        return self.driver.execute_script(script, *args)

    def fill(self, css: str, value: str) -> None:
        element = self.find(css)
        element.clear()
        element.send_keys(value)

    def chart(self, canvas_id: str) -> dict[str, Any]:
        state = self.js(CHART_STATE_JS, canvas_id)
        check(state is not None, f"no Chart.js instance on #{canvas_id}")
        result: dict[str, Any] = state
        return result

    def series(self, canvas_id: str) -> dict[str, int]:
        return {d["label"]: d["n"] for d in self.chart(canvas_id)["datasets"]}

    def browser_today(self) -> str:
        return str(self.js("return (await import('./static/format.js')).todayIso();"))

    def api(self, path: str) -> Any:
        """The answer at ``path``; a paged list as every item of it."""
        url = f"/v1/subjects/{self.service.subject_id}{path}"
        body = self.service.get(url)
        if not (isinstance(body, dict) and set(body) == {"items", "total", "limit", "offset"}):
            return body
        items = list(body["items"])
        sep = "&" if "?" in url else "?"
        while len(items) < body["total"]:
            page = self.service.get(f"{url}{sep}limit=1000&offset={len(items)}")
            if not page["items"]:
                break
            items.extend(page["items"])
        return items

    def screenshot(self, name: str, full_page: bool = True) -> Path:
        path = self.out / name
        size = self.driver.get_window_size()
        if full_page:
            self.js("window.scrollTo(0, 0)")
            height = int(self.js("return document.documentElement.scrollHeight"))
            self.driver.set_window_size(size["width"], min(max(height + 140, 800), 8000))
            time.sleep(0.3)  # let Chart.js redraw after the resize
        self.driver.save_screenshot(str(path))
        if full_page:
            self.driver.set_window_size(size["width"], size["height"])
        return path

    # steps, in order

    def login_rejects_a_wrong_token(self) -> None:
        self.driver.get(self.service.base_url + "/dashboard")
        token = self.wait(lambda d: d.find_element(By.ID, "login-token"), "the login form")
        check(self.js("return document.activeElement.id") == "login-token", "token not focused")
        token.send_keys("bct_not-a-real-token", Keys.ENTER)
        message = self.wait_text("#login-token-error", "the refused-token error")
        check("refused" in message, f"unexpected login error: {message!r}")
        check(token.get_attribute("aria-invalid") == "true", "token field not marked invalid")

    def login_with_the_token(self) -> None:
        self.fill("#login-token", self.service.token)
        self.find("#login-token").send_keys(Keys.ENTER)
        self.wait(
            lambda d: d.find_elements(By.CSS_SELECTOR, "#subject-table tr[data-loaded]"),
            "the subject list",
        )
        stored = self.js("return sessionStorage.getItem('bodycomp.token')")
        check(stored == self.service.token, "the token is not kept in sessionStorage")

    def subject_list_shows_the_summary(self) -> None:
        rows = self.driver.find_elements(By.CSS_SELECTOR, "#subject-table tbody tr")
        check(len(rows) == 1, f"expected the demo subject alone, got {len(rows)} rows")
        row = rows[0]
        check(row.get_attribute("data-loaded") == "true", "the row's summary failed to load")
        check(row.get_attribute("data-subject") == self.service.subject_id, "wrong subject")
        attention, *cells = [c.text.strip() for c in row.find_elements(By.CSS_SELECTOR, "td")]
        days = self.api("/days")
        rec = self.api("/recommendation")
        dxa = self.api("/measurements")
        today = self.browser_today()
        weight = [d for d in days if d["weight_kg"] is not None][-1]
        shown_weight = float(cells[0].split(" kg")[0])
        check(abs(shown_weight - weight["weight_kg"]) <= 0.051, f"latest weight {cells[0]!r}")
        check(cells[0].endswith(f"on {weight['date']}"), f"latest weigh-in date {cells[0]!r}")
        distance = rec["output_kg"] - rec["reference_kg"]
        shown = float(cells[1].split(" kg")[0].replace("−", "-").replace("+", ""))
        check(abs(shown - distance) < 0.006, f"distance to plan {cells[1]!r} vs {distance:.3f}")
        since = epoch_day(today) - epoch_day(dxa[-1]["date"])
        check(cells[2] == f"{since} days ago ({dxa[-1]['date']})", f"latest DXA {cells[2]!r}")
        check(attention == "nothing", f"the demo subject needs no attention, shown {attention!r}")
        status = row.find_element(By.CSS_SELECTOR, "[data-status]").get_attribute("data-status")
        check(status == rec["status"], f"status {status!r}, API says {rec['status']!r}")
        missing = max(0, epoch_day(today) - epoch_day(days[-1]["date"]) - 1)
        badges = row.find_elements(By.CSS_SELECTOR, "[data-missing]")
        shown_missing = int(badges[0].get_attribute("data-missing") or 0) if badges else 0
        check(shown_missing == missing, f"missing logs {shown_missing}, expected {missing}")
        self.notes["list"] = cells
        self.screenshot("subjects.png", full_page=False)

    def keyboard_opens_the_subject(self) -> None:
        link = self.find("#subject-table tbody th a")
        self.js("document.activeElement.blur(); window.scrollTo(0, 0)")
        for _ in range(40):
            ActionChains(self.driver).send_keys(Keys.TAB).perform()
            if self.js("return document.activeElement") == link:
                break
        else:
            raise CheckFailed("Tab never reached the subject's link")
        ActionChains(self.driver).send_keys(Keys.ENTER).perform()
        self.wait(
            lambda d: d.find_elements(By.CSS_SELECTOR, "#subject-page[data-loaded-at]"),
            "the subject page",
        )
        check(
            self.js("return document.activeElement.id") == "subject-title",
            "focus did not move to the subject's heading",
        )

    def show_range(self, value: str) -> None:
        self.find(f"#chart-range input[value='{value}']").click()

    def charts_are_rendered(self) -> None:
        self.show_range("all")
        estimates = self.api("/estimates")
        days = self.api("/days")
        dxa = self.api("/measurements")
        recs = self.api("/recommendations")
        for canvas_id in CHART_IDS:
            state = self.chart(canvas_id)
            check(state["width"] > 200 and state["height"] > 100, f"#{canvas_id} has no size")
            check(state["inked"] > 500, f"#{canvas_id} looks blank")
            empty = [d["label"] for d in state["datasets"] if d["n"] == 0]
            check(not empty, f"#{canvas_id} has empty series {empty}")
        weight = self.series("chart-weight")
        check(weight["Estimated weight"] == len(estimates), f"estimated weight series {weight}")
        weighed = sum(d["weight_kg"] is not None for d in days)
        check(weight["Measured weight"] == weighed, f"measured weight series {weight}")
        composition = self.series("chart-composition")
        check(composition["DXA fat mass"] == len(dxa), f"DXA points {composition}")
        check(composition["Fat mass (estimated)"] == len(estimates), f"fat series {composition}")
        intake = self.series("chart-intake")
        logged = sum(d["energy_intake_kcal"] is not None for d in days)
        check(intake["Logged intake"] == logged, f"logged intake {intake}")
        check(intake["Recommended intake"] >= 1, f"recommended intake {intake}")
        reference = next(
            d for d in self.chart("chart-weight")["datasets"] if d["label"] == "Plan reference"
        )
        by_day = {int(p["x"]): float(p["y"]) for p in reference["points"]}
        for rec in recs:
            x = epoch_day(rec["date"])
            check(x in by_day, f"no reference point on {rec['date']}")
            gap = abs(by_day[x] - rec["reference_kg"])
            check(gap < REFERENCE_ATOL_KG, f"reference on {rec['date']} off by {gap:g} kg")
        for card in ("#rec-intake", "#rec-activity", "#rec-status", "#rec-reasons", "#rec-bounds",
                     "#est-weight", "#est-bias", "#est-adherence"):  # fmt: skip
            check(self.text(card) != "", f"{card} is empty")
        since = epoch_day(self.browser_today()) - epoch_day(dxa[-1]["date"])
        check(self.text("#est-dxa").startswith(f"{since} days ago"), "the page's latest DXA")
        change = self.api("/measurements/change")["since_baseline"]
        check(change is not None and change["fat_mass"] is not None, f"no change {change}")
        shown = self.text("#chg-baseline")
        verdict = change["fat_mass"]["verdict"].replace("_", " ")
        check(shown.startswith(f"{change['start']['date']} to {change['end']['date']}: fat "),
              f"the change since baseline {shown!r}")  # fmt: skip
        check(verdict in shown, f"the verdict {verdict!r} not in {shown!r}")
        legend = dict(
            self.js(
                "return Chart.getChart(document.getElementById('chart-weight'))"
                ".legend.legendItems.map(i => [i.text, i.pointStyle])"
            )
        )
        check(legend.get("Estimated weight") == "line", f"legend of a line {legend}")
        check(legend.get("Plan reference") == "line", f"legend of the reference {legend}")
        check(legend.get("Measured weight") == "circle", f"legend of the points {legend}")
        y_max, top = self.js(
            "const c = Chart.getChart(document.getElementById('chart-activity'));"
            "return [c.scales.y.max, Math.max(...c.data.datasets.filter(d => d.showLine !== false"
            " || d.label.startsWith('Recommended')).flatMap(d => d.data.map(p => p.y)))];"
        )
        plan_max = self.api("")["plan"]["bounds"]["activity_delta"]["max"]
        check(top <= y_max < plan_max, f"activity axis to {y_max}: data {top}, plan {plan_max}")
        self.show_range("30")
        shown = self.series("chart-weight")
        check(0 < shown["Estimated weight"] <= 30, f"30-day window shows {shown}")
        self.show_range("all")
        check("90%" in self.text("#est-fat"), "the fat estimate shows no interval")
        # bands around the estimated compartments and weight (decision 0023)
        for chart, label in (("chart-composition", "Fat"), ("chart-weight", "Weight")):
            labels = [d["label"] for d in self.chart(chart)["datasets"]]
            for edge in ("low", "high"):
                check(f"{label} 90% interval, {edge}" in labels, f"{chart} has no {label} band")

    def logging_a_day_updates_the_estimate(self) -> None:
        before = self.text("#est-date")
        n_before = self.series("chart-weight")["Estimated weight"]
        day = str(self.find("#day-date").get_attribute("value"))
        check(day == self.api("/recommendation")["date"], f"default log date {day!r}")
        last_weight = [d for d in self.api("/days") if d["weight_kg"] is not None][-1]
        weight = f"{last_weight['weight_kg'] - 0.2:.2f}"
        self.fill("#day-weight", weight)
        self.fill("#day-intake", "3000")
        self.fill("#day-activity", "2.5")
        self.find("#day-form button[type=submit]").click()
        self.wait_text("#day-form .form-ok", "the saved-day message")
        self.wait(lambda d: self.text("#est-date") != before, "the latest estimate to move on")
        after = self.text("#est-date")
        check(epoch_day(after) == epoch_day(before) + 1, f"estimate date {before} -> {after}")
        n_after = self.series("chart-weight")["Estimated weight"]
        check(n_after == n_before + 1, f"estimated weight points {n_before} -> {n_after}")
        stored = [d for d in self.api("/days") if d["date"] == day]
        check(bool(stored) and f"{stored[0]['weight_kg']:.2f}" == weight, "the day was not stored")
        self.notes["logged"] = {"date": day, "weight_kg": weight, "estimate": after}

    def an_invalid_value_shows_its_error(self) -> None:
        day = str(self.find("#day-date").get_attribute("value"))
        stored_before = [d for d in self.api("/days") if d["date"] == day]
        self.fill("#day-weight", "1000")
        self.find("#day-form button[type=submit]").click()
        message = self.wait_text("#day-weight-error", "the weight's error")
        check("400" in message, f"unexpected weight error {message!r}")
        field_box = self.js(
            "const i = document.getElementById('day-weight');"
            "const e = document.getElementById(i.getAttribute('aria-describedby'));"
            "return [i.getAttribute('aria-invalid'), e.id, i.parentElement === e.parentElement,"
            " document.activeElement === i];"
        )
        check(field_box[0] == "true", "the weight field is not marked invalid")
        check(field_box[1] == "day-weight-error", "the error is not the field's description")
        check(bool(field_box[2]), "the error is not next to its field")
        check(bool(field_box[3]), "focus did not move to the invalid field")
        check(self.text("#day-intake-error") == "", "an error landed on the wrong field")
        stored_after = [d for d in self.api("/days") if d["date"] == day]
        check(stored_after == stored_before, "the invalid day changed the stored day")
        self.fill("#day-weight", "")

    def a_dxa_result_is_recorded(self) -> None:
        n_before = self.series("chart-composition")["DXA fat mass"]
        self.fill("#dxa-fat", "500")
        self.find("#dxa-form button[type=submit]").click()
        message = self.wait_text("#dxa-fat-error", "the DXA fat error")
        check("400" in message, f"unexpected DXA error {message!r}")
        fat = self.api("/estimates")[-1]["fat_mass_kg"]
        self.fill("#dxa-fat", f"{fat - 0.3:.2f}")
        self.find("#dxa-form button[type=submit]").click()
        self.wait_text("#dxa-form .form-ok", "the saved-DXA message")
        self.wait(
            lambda d: self.series("chart-composition")["DXA fat mass"] == n_before + 1,
            "the new DXA point on the chart",
        )
        check(self.text("#dxa-fat-error") == "", "a stale DXA error stayed")

    def what_if_forecasts(self) -> None:
        self.find("#forecast-form input[name=mode][value=schedule]").click()
        self.fill("#fc-days", "60")
        self.fill("#fc-0-energy_intake_kcal", "-5")
        self.find("#forecast-form button[type=submit]").click()
        message = self.wait_text("#fc-0-energy_intake_kcal-error", "the schedule's error")
        check("greater than or equal to 0" in message, f"unexpected schedule error {message!r}")
        self.fill("#fc-0-energy_intake_kcal", "2900")
        self.find("#forecast-form button[type=submit]").click()
        self.wait(
            lambda d: self.js("return !!Chart.getChart(document.getElementById('chart-forecast'))"),
            "the schedule forecast",
            FORECAST_WAIT_S,
        )
        forecast = self.series("chart-forecast")
        check(forecast["Weight (forecast)"] == 61, f"schedule forecast series {forecast}")
        self.find("#forecast-form input[name=mode][value=plan]").click()
        self.fill("#fc-days", "45")
        self.find("#forecast-form button[type=submit]").click()
        self.wait(
            lambda d: self.series("chart-forecast").get("Weight (forecast)") == 46,
            "the plan forecast",
            FORECAST_WAIT_S,
        )
        mode = self.find("#whatif").get_attribute("data-forecast-mode")
        check(mode == "plan", f"forecast mode {mode!r}")
        check(self.text("#sum-forecast").startswith("After 45 days"), "no forecast summary")

    def what_if_compares_with_hall(self) -> None:
        """Ticking the box draws Hall's adult model beside the paper's; a subject Hall's model
        cannot take (here a minor) gets the API's message by the box and the paper's forecast."""
        self.find("#fc-compare-hall").click()
        self.find("#forecast-form button[type=submit]").click()
        self.wait(
            lambda d: self.series("chart-forecast").get("Weight (Hall's model)") == 46,
            "the Hall weight line",
            FORECAST_WAIT_S,
        )
        weight = self.series("chart-forecast")
        check(weight.get("Weight (paper's model)") == 46, f"forecast series {weight}")
        composition = self.series("chart-forecast-composition")
        check(composition.get("Fat mass (Hall's model)") == 46, f"composition {composition}")
        summary = self.text("#sum-forecast")
        check("on Hall's adult model" in summary and "Hall − paper" in summary, summary)
        models = self.find("#whatif").get_attribute("data-forecast-models")
        check(models == "paper hall", f"forecast models {models!r}")
        self.js("document.getElementById('whatif').scrollIntoView()")
        self.screenshot("whatif-hall.png", full_page=False)
        subject = f"/v1/subjects/{self.service.subject_id}"
        stored = self.service.get(subject)
        birth = stored["birth_date"]
        newborn = date.fromordinal(date.fromisoformat(stored["baseline"]["date"]).toordinal() - 1)
        self.service.patch(subject, {"birth_date": newborn.isoformat()})
        try:
            self.find("#forecast-form button[type=submit]").click()
            message = self.wait_text("#fc-compare-hall-error", "the Hall model's refusal")
            check("adult" in message, f"unexpected Hall error {message!r}")
            self.wait(
                lambda d: "Weight (Hall's model)" not in self.series("chart-forecast"),
                "the paper forecast alone",
                FORECAST_WAIT_S,
            )
            check(self.series("chart-forecast").get("Weight (forecast)") == 46, "no paper line")
        finally:
            self.service.patch(subject, {"birth_date": birth})
        self.find("#fc-compare-hall").click()  # leave the page as the screenshot shows it
        check(self.text("#fc-compare-hall-error") == "", "unticked, the refusal stayed")

    def everything_came_from_the_service(self) -> None:
        urls = self.js("return performance.getEntriesByType('resource').map(e => e.name)")
        foreign = [u for u in urls if not str(u).startswith(self.service.base_url)]
        check(not foreign, f"requests outside the service: {foreign}")
        errors = [
            entry["message"]
            for entry in console(self.driver)
            if entry["level"] == "SEVERE" and "status of 4" not in entry["message"]
        ]
        check(not errors, f"browser console errors: {errors}")

    def screenshot_of_the_subject_page(self) -> None:
        self.show_range("30")
        self.js("document.activeElement.blur()")
        path = self.screenshot("dashboard.png")
        check(path.stat().st_size > 20_000, "the screenshot is suspiciously small")

    def clinic_view_sorts_by_attention(self) -> None:
        """A subject with no log in the ten days since its baseline and no DXA comes before the
        demo subject, and its own page warns of the missing logs; both fit a 390 px phone."""
        today = date.fromisoformat(self.browser_today())
        stale = self.service.post("/v1/subjects", {
            "external_id": "stale-logs", "sex": "female",
            "baseline": {"date": date.fromordinal(today.toordinal() - 10).isoformat(),
                         "weight_kg": 88.0, "fat_mass_kg": 30.0, "energy_intake_kcal": 2800.0},
            "plan": {"output": "body_mass", "controller": "allocation_fl", "target_kg": 84.0,
                     "target_date": date.fromordinal(today.toordinal() + 120).isoformat()},
        })  # fmt: skip
        self.js("location.hash = '#/subjects'")
        self.wait(lambda d: d.find_elements(By.CSS_SELECTOR, "tbody[data-sorted]"), "the list")
        rows = self.driver.find_elements(By.CSS_SELECTOR, "#subject-table tbody tr")
        order = [r.get_attribute("data-subject") for r in rows]
        check(order == [stale["id"], self.service.subject_id], f"list order {order}")
        reasons = [
            b.get_attribute("data-reason")
            for b in rows[0].find_elements(By.CSS_SELECTOR, "[data-reason]")
        ]
        check("stale" in reasons and "dxa" in reasons, f"reasons shown {reasons}")
        self.screenshot("subjects.png", full_page=False)
        self.driver.set_window_size(390, 844)
        try:
            overflow = self.js("return document.documentElement.scrollWidth - window.innerWidth")
            check(overflow <= 0, f"the list is {overflow} px wider than a 390 px screen")
            self.screenshot("subjects-390.png", full_page=False)
            rows[0].find_element(By.CSS_SELECTOR, "th a").click()
            self.wait(
                lambda d: d.find_elements(By.CSS_SELECTOR, "#subject-page[data-loaded-at]"),
                "the stale subject's page",
            )
            notice = self.find("[data-slot=stale]")
            check(notice.is_displayed(), "no warning of the missing logs")
            check(notice.get_attribute("data-missing") == "10", "missing days on the page")
            overflow = self.js("return document.documentElement.scrollWidth - window.innerWidth")
            check(overflow <= 0, f"the subject page is {overflow} px wider than 390 px: "
                  f"{self.js(WIDEST_JS)}")  # fmt: skip
            self.screenshot("subject-390.png", full_page=False)
        finally:
            self.driver.set_window_size(1400, 1000)

    def an_estimated_baseline_says_so(self) -> None:
        """A subject created from sex, age, height and weight alone (no DXA, no intake): its
        page says which baseline figures were estimated and with which equation, and warns
        when its latest recommendation was held back by a safety limit (as the API says)."""
        today = date.fromisoformat(self.browser_today())
        start = date.fromordinal(today.toordinal() - 6)
        created = self.service.post("/v1/subjects", {
            "external_id": "clinic-baseline", "sex": "female", "birth_date": "1950-05-01",
            "height_cm": 152.0, "baseline": {"date": start.isoformat(), "weight_kg": 54.0},
            "plan": {"output": "body_mass", "controller": "allocation_fl", "target_kg": 52.0,
                     "target_date": date.fromordinal(today.toordinal() + 150).isoformat()},
        })  # fmt: skip
        sources = created["baseline"]["sources"]
        check(sources["fat_mass_kg"]["source"] == "estimated", f"API sources {sources}")
        days = [{"date": date.fromordinal(start.toordinal() + k).isoformat(), "weight_kg": 54.0}
                for k in range(6)]  # fmt: skip
        self.service.post(f"/v1/subjects/{created['id']}/days", {"days": days})
        self.js(f"location.hash = '#/subjects/{created['id']}'")
        self.wait(
            lambda d: (
                self.js("return document.getElementById('subject-title')?.textContent")
                == "clinic-baseline"
                and d.find_elements(By.CSS_SELECTOR, "#subject-page[data-loaded-at]")
            ),
            "the estimated subject's page",
        )
        fat = self.text("#base-fat")
        check("estimated (Jackson et al. 2002" in fat, f"baseline fat shown as {fat!r}")
        intake = self.text("#base-intake")
        check("estimated (Mifflin–St Jeor 1990" in intake and "1.60" in intake, intake)
        ecf = self.text("#base-ecf")
        check(ecf.endswith("estimated (Silva et al., from sex, age, height and weight)"), ecf)
        kinds = self.js(
            "return [...document.querySelectorAll('#baseline [data-source]')]"
            ".map(e => e.dataset.source)"
        )
        check(kinds == ["estimated", "derived", "estimated", "estimated"], f"sources {kinds}")
        rec = self.service.get(f"/v1/subjects/{created['id']}/recommendation")
        limits = ("clinical_floor", "max_weekly_loss", "max_lean_fraction_of_loss")
        safety = [b for b in rec["active_bounds"] if b in limits]
        notice = self.find("#safety-notice")
        check(notice.is_displayed() == bool(safety), f"safety notice vs active bounds {safety}")
        check((notice.get_attribute("data-bounds") or "").split() == safety, "notice's bounds")
        if safety:
            check(self.text("#safety-notice").startswith("Safety limit:"), "notice text")
        self.notes["safety"] = safety
        self.screenshot("subject-estimated-baseline.png", full_page=False)


STEPS = (
    Flow.login_rejects_a_wrong_token,
    Flow.login_with_the_token,
    Flow.subject_list_shows_the_summary,
    Flow.keyboard_opens_the_subject,
    Flow.charts_are_rendered,
    Flow.logging_a_day_updates_the_estimate,
    Flow.an_invalid_value_shows_its_error,
    Flow.a_dxa_result_is_recorded,
    Flow.what_if_forecasts,
    Flow.what_if_compares_with_hall,
    Flow.everything_came_from_the_service,
    Flow.screenshot_of_the_subject_page,
    Flow.clinic_view_sorts_by_attention,
    Flow.an_estimated_baseline_says_so,
)


def run(out: Path) -> tuple[int, int, int]:
    """Run the steps in order, stopping at the first failure; (passed, failed, skipped)."""
    passed = 0
    with (
        tempfile.TemporaryDirectory(prefix="bodycomp-e2e-") as folder,
        running_service(Path(folder)) as service,
        chromium() as driver,
    ):
        flow = Flow(driver, service, out)
        for index, step in enumerate(STEPS):
            name = step.__name__.replace("_", " ")
            started = time.monotonic()
            try:
                step(flow)
            except (CheckFailed, WebDriverException, KeyError, StopIteration) as exc:
                reason = exc.msg if isinstance(exc, WebDriverException) else exc
                log.error("FAIL  %s: %s", name, reason)
                _save_failure(flow)
                shutil.copy(service.log_path, out / "serve.log")
                return passed, 1, len(STEPS) - index - 1
            passed += 1
            log.info("ok    %s (%.1f s)", name, time.monotonic() - started)
    return passed, 0, 0


def _save_failure(flow: Flow) -> None:
    try:
        flow.screenshot("failure.png")
        (flow.out / "failure.html").write_text(flow.driver.page_source)
        lines = "\n".join(str(e) for e in console(flow.driver))
        (flow.out / "console.log").write_text(lines)
    except WebDriverException as exc:
        log.error("could not save the failure artifacts: %s", exc)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--out", type=Path, default=Path("runs/e2e"), help="artifact folder")
    parser.add_argument(
        "--figure", type=Path, help="also copy the README's screenshots to this folder"
    )
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s", stream=sys.stderr)
    args.out.mkdir(parents=True, exist_ok=True)
    for stale in ("dashboard.png", "failure.png", "failure.html", "console.log", "serve.log"):
        (args.out / stale).unlink(missing_ok=True)
    passed, failed, skipped = run(args.out)
    if not failed:
        log.info("screenshots in %s: dashboard.png, subjects.png, subjects-390.png", args.out)
        if args.figure:
            args.figure.mkdir(parents=True, exist_ok=True)
            for name in ("dashboard.png", "subjects-390.png"):
                shutil.copy(args.out / name, args.figure / name)
    else:
        log.error("artifacts in %s", args.out)
    sys.stdout.write(f"dashboard-e2e: {passed} passed, {failed} failed, {skipped} skipped\n")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
