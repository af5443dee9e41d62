"""Parameter identification on top of tdyn (DESIGN.md section 6). Its modules arrive with the identification issue; tdyn never imports this package."""
