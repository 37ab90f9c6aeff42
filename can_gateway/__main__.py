from can_gateway.cli import main

raise SystemExit(main())
