from microrheo.cli import main

raise SystemExit(main())
