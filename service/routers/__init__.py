"""One router a domain, each with its prefix and tags; :mod:`service.app` assembles them."""
