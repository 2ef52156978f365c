# Prefect 3 deployments of equicycle.
#
#   equicycle serve                      # serve both deployments from this file (no work pool needed)
#   prefect deployment run 'cycle-order/order' --params "{\"order\": $(cat data/orders/example-urban-nedc.json)}"
#
# `equicycle serve` reads this file: entrypoint, parameters, schedules (cron + timezone; override with
# --cron/--timezone or EQUICYCLE_REFRESH_CRON / EQUICYCLE_REFRESH_TZ), description and tags.
# `prefect deploy --all` also works with a process work pool:
#   prefect work-pool create equicycle-process --type process && prefect worker start --pool equicycle-process
name: equicycle
prefect-version: 3.9.4

build: null
push: null
pull:
  - prefect.deployments.steps.set_working_directory:
      directory: "{{ $EQUICYCLE_ROOT }}"

deployments:
  - name: nightly
    entrypoint: flows/refresh.py:refresh_fleet_db
    description: "Nightly fleet database refresh: ingest new logs from the landing folder, update statistics, categories and TPMs."
    tags: [equicycle, refresh]
    parameters:
      landing: data/landing
      report_dir: out/refresh
    schedules:
      - cron: "0 2 * * *"
        timezone: "Europe/Stockholm"
        active: true
    work_pool:
      name: equicycle-process

  - name: compact
    entrypoint: flows/compact.py:compact_warehouse_flow
    description: "Weekly compaction of the warehouse's small Delta files (OPTIMIZE; never drives, never VACUUM: pinned versions stay readable)."
    tags: [equicycle, maintenance]
    parameters:
      min_files: 8
    schedules:
      - cron: "30 3 * * 0"
        timezone: "Europe/Stockholm"
        active: true
    work_pool:
      name: equicycle-process

  - name: order
    entrypoint: flows/order.py:cycle_order
    description: "Run one cycle order (parameter `order`: the order JSON object or a path to it) and deliver to out/<order_id>/."
    tags: [equicycle, order]
    parameters:
      out: out
    schedules: []
    work_pool:
      name: equicycle-process
