#!/bin/sh
# A scripted device for the tests: answers each request line with its next argument.
# Special arguments: `hang` (read the request, never answer), `exit:N` (read the request,
# exit with status N), `stderr:TEXT` (write TEXT to standard error, read nothing).
for reply in "$@"; do
  case "$reply" in
    stderr:*) echo "${reply#stderr:}" >&2; continue ;;
  esac
  read -r line || exit 0
  case "$reply" in
    hang) exec sleep 30 ;;
    exit:*) exit "${reply#exit:}" ;;
    *) printf '%s\n' "$reply" ;;
  esac
done
